"""``perchlink log``: inspect, export, import and recover recordings (MCAP files, tlogs, DataFlash, ULog)."""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from ..errors import InputError
from ._common import add_foxglove_arg, add_json_arg, foxglove_arg, print_json, print_table, require_file


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("log", help="inspect, export, import (tlog, DataFlash, ULog) and recover recordings",
                              description="Tools for perchlink's MCAP recordings and for importing flight logs "
                                          "(MAVLink tlogs, ArduPilot DataFlash .bin/.log, PX4 ULog .ulg).")
    sub = p.add_subparsers(dest="log_command", metavar="ACTION")
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])

    q = sub.add_parser("info", help="duration, topics, counts, rates, metadata, gaps, damage")
    q.add_argument("file", help="MCAP recording")
    add_json_arg(q)
    q.set_defaults(func=_info)

    q = sub.add_parser("export", help="one topic to CSV/Parquet, or the raw MAVLink frames to a tlog")
    q.add_argument("file", help="MCAP recording")
    q.add_argument("--topic", help="topic to export as a table (e.g. /sim/state)")
    q.add_argument("--csv", metavar="OUT", help="CSV file to write ('-' = standard output; the default)")
    q.add_argument("--parquet", metavar="OUT", help="Parquet file to write (needs pyarrow)")
    q.add_argument("--tlog", metavar="OUT", help="rebuild a MAVLink .tlog from the raw frames")
    q.add_argument("--direction", choices=("in", "out"), default=None,
                   help="with --tlog: only frames received (in) or sent (out); default both")
    add_json_arg(q)
    q.set_defaults(func=_export)

    q = sub.add_parser("import", help="convert a flight log (tlog, DataFlash .bin/.log, ULog .ulg) to MCAP",
                       description="Convert a flight log to MCAP, every message type and field kept. The "
                                   "format is found from the file's content, not its name; a file that is not "
                                   "what --format says is refused.")
    q.add_argument("file", help="flight log: MAVLink tlog, ArduPilot DataFlash (binary or text), PX4 ULog")
    q.add_argument("-o", "--output", required=True, help="MCAP file to write")
    q.add_argument("--format", choices=("auto", "tlog", "dataflash", "ulog"), default="auto",
                   help="what the file must be (default: auto = detect from the content)")
    q.add_argument("--aircraft", default=None, metavar="FILE|NAME",
                   help="aircraft to draw in Foxglove's 3-D panel (default: none, the body frame only)")
    add_foxglove_arg(q)
    add_json_arg(q)
    q.set_defaults(func=_import)

    q = sub.add_parser("recover", help="copy everything readable from a damaged MCAP into a complete one")
    q.add_argument("file", help="damaged or unfinished MCAP recording")
    q.add_argument("-o", "--output", required=True, help="MCAP file to write")
    add_json_arg(q)
    q.set_defaults(func=_recover)


# ---------------------------------------------------------------- info


def _info_dict(log) -> dict:
    topics = []
    for name, n in log.topics.items():
        t = log.topic_times(name)
        span = float(t.max() - t.min()) if len(t) else 0.0
        ch = next(c for c in log.channels.values() if c.topic == name)
        sc = log.schemas.get(ch.schema_id)
        topics.append({"topic": name, "messages": n, "rate_hz": (n - 1) / span if span > 0 else None,
                       "t_start": float(t.min()) if len(t) else None, "t_end": float(t.max()) if len(t) else None,
                       "encoding": ch.message_encoding, "schema": sc.name if sc else None,
                       "missing": log.missing(name)})
    return {
        "file": str(log.path), "bytes": log.file_size, "library": log.library,
        "complete": not log.truncated, "truncated": log.truncated,
        "duration": log.duration, "t_start": log.t_start, "t_end": log.t_end,
        "messages": log.message_count, "topics": topics,
        "gaps": {k: [list(g) for g in v] for k, v in log.gaps.items()},
        "attachments": {k: {"bytes": len(v), "media_type": log.attachment_media_types.get(k)}
                        for k, v in log.attachments.items()},
        "metadata": log.metadata, "events": len(log.events), "warnings": list(log.warnings),
        "source": _source(log), "events_by_kind": _kinds(log.events),
        "modes": [{"t": e["t"], "mode": e.get("mode", e.get("text"))} for e in log.events
                  if e.get("kind") == "mode"],
    }


def _source(log) -> dict | None:
    """What an imported log came from (the ``perchlink.import`` metadata record), or None."""
    md = log.metadata.get("perchlink.import")
    if md is None:
        return None
    out = {k: md[k] for k in ("source_format", "source_file", "sha256", "vehicle", "firmware", "clock")
           if k in md}
    out.setdefault("source_format", "tlog" if "first_epoch_us" in md else "?")
    if "stats" in md:
        try:
            st = json.loads(md["stats"])
            out["complete"] = st.get("complete")
            out["stopped_at"] = st.get("stopped_at")
            out["skipped_bytes"] = st.get("skipped_bytes")
            out["time_outliers"] = st.get("time_outliers")
            out["last_good_time"] = st.get("last_good_time")
        except ValueError:
            pass
    return out


def _kinds(events: list[dict]) -> dict[str, int]:
    out: dict[str, int] = {}
    for e in events:
        k = str(e.get("kind", "event"))
        out[k] = out.get(k, 0) + 1
    return out


_FORMAT_NAMES = {"tlog": "MAVLink tlog", "dataflash_bin": "ArduPilot DataFlash binary log",
                 "dataflash_text": "ArduPilot DataFlash text log", "ulog": "PX4 ULog"}
_MAX_EVENTS = 30
_MAX_KEYS = 40


def _num(v) -> str:
    return f"{v:.3f}" if isinstance(v, (int, float)) else "?"


def _info(args: argparse.Namespace) -> int:
    from ..recording import read_log

    log = read_log(args.file)
    d = _info_dict(log)
    if args.json:
        print_json(d)
        return 0
    state = "TRUNCATED (unfinished or damaged)" if log.truncated else "complete"
    print(f"file:      {d['file']} ({d['bytes']} bytes, {state})")
    print(f"written:   {d['library'] or '?'}")
    print(f"duration:  {d['duration']:.3f} s (log time {d['t_start']:.3f} .. {d['t_end']:.3f} s), "
          f"{d['messages']} messages, {d['events']} events")
    src = d["source"]
    if src:
        print(f"imported:  {_FORMAT_NAMES.get(src['source_format'], src['source_format'])} "
              f"{src.get('source_file', '')}" + (f" (sha256 {src['sha256'][:16]}...)" if src.get("sha256") else ""))
        if src.get("vehicle") or src.get("firmware"):
            print(f"vehicle:   {src.get('vehicle') or '?'}; firmware: {src.get('firmware') or '?'}")
        if src.get("clock"):
            print(f"clock:     {src['clock']}")
        if src.get("complete") is False:
            stop = src.get("stopped_at") or {}
            print("source:    INCOMPLETE: " + "; ".join(x for x in (
                stop.get("reason") and f"stopped at byte {stop.get('offset')} "
                f"(t = {_num(stop.get('time'))} s): {stop['reason']}",
                src.get("skipped_bytes") and f"{src['skipped_bytes']} damaged bytes skipped") if x))
        if src.get("time_outliers"):
            print(f"note:      {len(src['time_outliers'])} messages stamped far outside the rest of the log "
                  "(they stretch the duration): " + ", ".join(f"{tp} at {t:.3f} s" for tp, t in
                                                               src["time_outliers"][:5]))
    if d["topics"]:
        print()
        print_table(d["topics"], [("topic", "topic", "{}"), ("messages", "messages", "{}"),
                                  ("rate_hz", "rate [Hz]", "{:.1f}"), ("missing", "missing", "{}"),
                                  ("schema", "schema", "{}")])
    if d["attachments"]:
        print("\nattachments:")
        for k, v in d["attachments"].items():
            print(f"  {k} ({v['bytes']} bytes, {v['media_type']})")
    if d["modes"]:
        print("\nflight modes:")
        t_end = (src or {}).get("last_good_time") or d["t_end"]  # not stretched by outliers
        for i, m in enumerate(d["modes"]):
            end = d["modes"][i + 1]["t"] if i + 1 < len(d["modes"]) else max(t_end, m["t"])
            print(f"  {m['t']:10.3f} s  {m['mode']}  ({end - m['t']:.1f} s)")
    other = [e for e in log.events if e.get("kind") != "mode"]
    if other:
        print(f"\nevents ({', '.join(f'{k}: {n}' for k, n in d['events_by_kind'].items())}):")
        for e in other[:_MAX_EVENTS]:
            print(f"  {e['t']:10.3f} s  [{e.get('kind', 'event')}] {e.get('text', '')}")
        if len(other) > _MAX_EVENTS:
            print(f"  ... {len(other) - _MAX_EVENTS} more (--json lists them all in the metadata summary)")
    if d["metadata"]:
        print("\nmetadata:")
        for name, md in d["metadata"].items():
            if len(md) > _MAX_KEYS:
                print(f"  {name}: {len(md)} entries (see --json)")
                continue
            print(f"  {name}:")
            for k, v in md.items():
                v = v if len(v) <= 100 else v[:97] + "..."
                print(f"    {k} = {v}")
    if d["gaps"]:
        print("\ngaps (missing sequence numbers):")
        for k, v in d["gaps"].items():
            print(f"  {k}: " + ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in v))
    if d["warnings"]:
        print("\nwarnings:")
        for w in d["warnings"]:
            print(f"  {w}")
    return 0


# ---------------------------------------------------------------- export


def _flat(cols: dict[str, np.ndarray]) -> tuple[list[str], list[np.ndarray]]:
    names, arrays = [], []
    for k, v in cols.items():
        if v.ndim == 2:
            for i in range(v.shape[1]):
                names.append(f"{k}[{i}]")
                arrays.append(v[:, i])
        else:
            names.append(k)
            arrays.append(v)
    return names, arrays


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    return str(v)


def _csv_list(a: np.ndarray) -> list:
    """Values of one column for CSV: integral float columns (MAVLink integer fields, _seq) as ints."""
    if a.dtype.kind == "f":
        fin = a[np.isfinite(a)]
        if len(fin) and np.all(fin == np.round(fin)) and np.all(np.abs(fin) < 2**53):
            return [int(v) if math.isfinite(v) else None for v in a.tolist()]
    return a.tolist()


def _write_csv(cols: dict[str, np.ndarray], out) -> int:
    names, arrays = _flat(cols)
    w = csv.writer(out, lineterminator="\n")
    w.writerow(names)
    lists = [_csv_list(a) for a in arrays]
    lists[0] = arrays[0].tolist()  # time stays a float column
    for row in zip(*lists):
        w.writerow([_cell(v) for v in row])
    return len(lists[0]) if lists else 0


def _check_out(path: str, src: str) -> None:
    if path == "-":
        return
    parent = Path(path).resolve().parent
    if not parent.is_dir():
        raise InputError("output folder does not exist", file=path)
    if Path(path).exists() and Path(path).resolve() == Path(src).resolve():
        raise InputError("the output would overwrite the input", file=path)


def _export(args: argparse.Namespace) -> int:
    from ..recording import convert, read_log

    require_file(args.file, "recording")
    if args.tlog:
        if args.topic or args.csv or args.parquet:
            raise InputError("--tlog exports the raw frames; do not combine it with --topic/--csv/--parquet")
        _check_out(args.tlog, args.file)
        res = convert.export_tlog(args.file, args.tlog, args.direction)
        if args.json:
            print_json(res)
        else:
            print(f"wrote {res['output']}: {res['frames']} MAVLink frames, {res['bytes']} bytes", file=sys.stderr)
        return 0
    if not args.topic:
        raise InputError("say what to export: --topic TOPIC (with --csv/--parquet) or --tlog OUT")
    log = read_log(args.file)
    cols = log.arrays(args.topic)
    n = len(cols["t"])
    outputs = []
    if args.parquet:
        _check_out(args.parquet, args.file)
        try:
            import pyarrow.parquet as pq
        except ImportError:
            raise InputError("--parquet needs pyarrow, which is not installed (pip install pyarrow); "
                             "use --csv instead") from None
        pq.write_table(log.table(args.topic), args.parquet)
        outputs.append(args.parquet)
    if args.csv or not args.parquet:
        target = args.csv or "-"
        _check_out(target, args.file)
        if target == "-":
            try:
                _write_csv(cols, sys.stdout)
                sys.stdout.flush()
            except BrokenPipeError:  # e.g. piped into head: not an error
                os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
                return 0
        else:
            with open(target, "w", newline="", encoding="utf-8") as f:
                _write_csv(cols, f)
        outputs.append(target)
    msg = {"topic": args.topic, "rows": n, "columns": len(_flat(cols)[0]), "outputs": outputs,
           "truncated_source": log.truncated, "warnings": list(log.warnings)}
    if args.json and "-" not in outputs:
        print_json(msg)
    else:
        print(f"exported {args.topic}: {n} rows, {msg['columns']} columns -> {', '.join(outputs)}",
              file=sys.stderr)
    return 0


# ---------------------------------------------------------------- import / recover


def _import(args: argparse.Namespace) -> int:
    from ..recording import convert

    require_file(args.file, "flight log")
    _check_out(args.output, args.file)
    aircraft = None
    if args.aircraft is not None:
        from ..geometry.aircraft import load_aircraft, resolve_aircraft

        aircraft = load_aircraft(resolve_aircraft(args.aircraft))
    res = convert.import_log(args.file, args.output, args.format, foxglove=foxglove_arg(args), aircraft=aircraft)
    if args.json:
        print_json(res)
        return 0
    if res["source_format"] == "tlog":
        _print_tlog(res)
    else:
        _print_import(res)
    fox = res.get("foxglove")
    if fox:
        print(f"  Foxglove topics: {fox.get('error') or 'attitude ' + fox.get('attitude', '?')}; position "
              f"{fox.get('position', '?')}; aircraft {fox.get('aircraft') or 'none (--aircraft draws one)'}")
    return 0


def _print_import(res: dict) -> None:
    name = _FORMAT_NAMES.get(res["source_format"], res["source_format"])
    span = ""
    if res.get("first_time") is not None:
        span = f", log time {res['first_time']:.3f} .. {res['last_time']:.3f} s"
    print(f"wrote {res['output']}: {name}, {res['messages']} messages of {res['types']} types on "
          f"{res['topics']} topics{span}")
    print(f"  vehicle: {res.get('vehicle') or '?'}; firmware: {res.get('firmware') or '?'}")
    print(f"  parameters: {res.get('parameters', 0)}"
          + (f" ({res['parameter_changes']} changed in flight)" if res.get("parameter_changes") else "")
          + f"; events: {res.get('events', 0)}")
    if res.get("modes"):
        print("  modes: " + ", ".join(f"{m} at {t:.1f} s" for t, m in res["modes"][:12])
              + (" ..." if len(res["modes"]) > 12 else ""))
    if res.get("skipped_bytes"):
        regs = res.get("skipped_regions") or []
        print(f"  DAMAGED: {res['skipped_bytes']} bytes skipped in {res.get('skipped_regions_total', len(regs))} "
              "places (" + ", ".join(f"{n} at byte {o}" for o, n in regs[:5]) + ")")
    if res.get("unknown_types"):
        print("  records of types with no FMT definition (skipped): "
              + ", ".join(f"{k} x{n}" for k, n in list(res["unknown_types"].items())[:10]))
    if res.get("bad_records"):
        print(f"  records that could not be decoded (skipped): {res['bad_records']}")
    if res.get("time_outliers"):
        print(f"  {len(res['time_outliers'])} messages stamped far outside the rest of the log (kept as "
              "stamped): " + ", ".join(f"{tp} at {t:.3f} s" for tp, t in res["time_outliers"][:5]))
    if res.get("dropouts"):
        print(f"  logging dropouts: {res['dropouts']} ({res.get('dropout_ms', 0)} ms)")
    stop = res.get("stopped_at")
    if stop:
        print(f"  INCOMPLETE: read {res.get('bytes_read')} of {res.get('bytes')} bytes; stopped at byte "
              f"{stop.get('offset')} (last good log time {_num(stop.get('time'))} s): {stop.get('reason')}")
    else:
        print(f"  complete: read all {res.get('bytes')} bytes")


def _print_tlog(res: dict) -> None:
    print(f"wrote {res['output']}: {res['records']} records, {res['decoded']} decoded "
          f"(MAVLink 1: {res['mavlink1']}, 2: {res['mavlink2']}, signed: {res['signed']})")
    print(f"  unknown message ids (kept raw): {res['unknown_total']}"
          + (f" {res['unknown']}" if res["unknown"] else ""))
    print(f"  bad CRC (dropped): {res['bad_crc']}, other bad frames: {res['bad_frames']}, "
          f"unparsable bytes skipped: {res['skipped_bytes']}, incomplete tail: {res['truncated_tail']} bytes")
    if res["first_us"] is not None:
        span = (res["last_us"] - res["first_us"]) / 1e6
        print(f"  time: {span:.3f} s from epoch {res['first_us']} us; link-level loss by MAVLink "
              f"sequence: {res['link_lost']} frames")
    if res.get("vehicle"):
        print(f"  vehicle: {res['vehicle']}" + (f"; firmware: {res['firmware']}" if res.get("firmware") else ""))
    if res.get("modes") or res.get("parameters"):
        print(f"  parameters: {res.get('parameters', 0)} ({res.get('parameter_changes', 0)} changed); modes: "
              + (", ".join(f"{m} at {t:.1f} s" for t, m in res["modes"][:12]) or "none"))


def _recover(args: argparse.Namespace) -> int:
    from ..recording import convert

    require_file(args.file, "recording")
    _check_out(args.output, args.file)
    res = convert.recover(args.file, args.output)
    if args.json:
        print_json(res)
        return 0
    pct = 100.0 * res["bytes_read"] / res["file_size"] if res["file_size"] else 0.0
    print(f"wrote {res['output']}: {res['messages']} messages on {len(res['topics'])} topics, "
          f"{res['duration']:.3f} s; read {res['bytes_read']} of {res['file_size']} bytes ({pct:.1f} %)")
    for k, v in res["topics"].items():
        print(f"  {k}: {v}")
    for w in res["warnings"]:
        print(f"  warning: {w}")
    if not res["truncated"] and not res["warnings"]:
        print("  (the source was already complete)")
    return 0
