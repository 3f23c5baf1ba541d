"""Import speed: ``perchlink log import`` against the source readers alone, on the same files.

    python benchmarks/bench_import.py [--repeat N] [--clock wall|cpu] [--logs DIR] [FILE ...]

For each log (default: the DataFlash and ULog files in ``../shared/logs`` or ``$PERCHLINK_SHARED_LOGS``)
prints messages/s of

* the source reader alone: pymavlink's ``DFReader_binary`` / ``DFReader_text`` iterating every message
  and touching every field (``getattr`` of each column), or pyulog's ``ULog(path)`` load;
* perchlink's import (read + convert + write the MCAP file, with the Foxglove topics);

and the ratio import time / reader time (goal: <= 1.5). Best of ``--repeat`` runs of each, in the
same process; ``--clock cpu`` times the CPU the process spends (all threads: the import's chunk
compression runs on worker threads) instead of wall time, steadier on a loaded machine.
``read s`` is perchlink's own reading of the source: for ULog :func:`perchlink.recording.ulog.read_ulog`
(pyulog for the definitions, numpy for the data section), for DataFlash pymavlink as the reader column.
``writer s`` is perchlink's MCAP writer (``mcap_bulk.ChunkWriter``) alone writing the same (already
JSON-encoded) messages as the import does: one ``add_message`` each for DataFlash (zstd level 3), one
``add_messages`` call for ULog (zstd level 1); ``encode s`` (ULog) is the JSON encoding alone
(``ulog.encode_rows`` over the arrays read). The import cannot be faster than read + encode + writer,
so ``floor`` = (read + encode + writer) / reader is the best ratio this design (these JSON messages,
zstd-compressed chunks) can reach; for DataFlash the encoding is interleaved with pymavlink's reading
and not timed apart (encode s = 0). A DataFlash text log is made from the last binary log (as the
tests do) unless files are given.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from perchlink.recording import convert  # noqa: E402
from perchlink.recording.formats import detect_format  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def read_dataflash(path: Path, text: bool) -> int:
    from pymavlink import DFReader

    r = (DFReader.DFReader_text if text else DFReader.DFReader_binary)(str(path), zero_time_base=True)
    n = 0
    while (m := r.recv_msg()) is not None:
        for c in m.fmt.columns:
            getattr(m, c)
        n += 1
    r.close()
    return n


def read_ulog(path: Path) -> int:
    from pyulog import ULog

    u = ULog(str(path))
    return sum(len(d.data["timestamp"]) for d in u.data_list)


CLOCK = time.perf_counter


def best(fn, repeat: int) -> tuple[float, object]:
    t_best, out = float("inf"), None
    for _ in range(repeat):
        t0 = CLOCK()
        out = fn()
        t_best = min(t_best, CLOCK() - t0)
    return t_best, out


def read_ulog_own(path: Path) -> int:
    from perchlink.recording.ulog import read_ulog

    u = read_ulog(path.read_bytes())
    return sum(len(d.data["timestamp"]) for d in u.data_list)


def write_only(mcap_path: Path, bulk: bool) -> float:
    """Seconds perchlink's MCAP writer alone takes to write the messages of ``mcap_path`` again."""
    import io

    import numpy as np

    from perchlink.recording import read_log
    from perchlink.recording.mcap_bulk import ChunkWriter

    log = read_log(mcap_path)
    recs = [(cid, seq, lt, pt, bytes(d)) for cid, seq, lt, pt, d in log.iter_records()]
    f = io.BytesIO()
    w = ChunkWriter(f, chunk_size=1 << 20, compression="zstd", level=1 if bulk else None)
    w.start()
    ids = {}
    for cid, ch in log.channels.items():
        sid = w.register_schema(f"s{cid}", "jsonschema", b"{}")
        ids[cid] = w.register_channel(ch.topic, ch.message_encoding, sid)
    if bulk:
        cols = [np.array([r[i] for r in recs], dtype=np.uint64) for i in range(4)]
        cols[0] = np.array([ids[c] for c in cols[0].tolist()], dtype=np.uint16)
        datas = [r[4] for r in recs]
        t0 = CLOCK()
        w.add_messages(cols[0], cols[1], cols[2], cols[3], datas)
    else:
        t0 = CLOCK()
        for cid, seq, lt, pt, d in recs:
            w.add_message(ids[cid], log_time=lt, data=d, publish_time=pt, sequence=seq)
    w.finish()
    return CLOCK() - t0


def encode_ulog(path: Path) -> float:
    """Seconds the ULog import's JSON encoding alone takes (every topic of the arrays read)."""
    from perchlink.recording.ulog import encode_rows, read_ulog

    u = read_ulog(path.read_bytes())
    t0 = CLOCK()
    for d in u.data_list:
        names = [f.field_name for f in d.field_data]
        encode_rows(names, [d.data[k] for k in names])
    return CLOCK() - t0


def make_text_log(src: Path, dst: Path) -> None:
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(src), zero_time_base=True)
    with open(dst, "w", encoding="utf-8") as f:
        while (m := r.recv_msg()) is not None:
            if m.get_type() == "FILE":
                continue
            vals = [repr(v) if isinstance(v, float) else str(v) for v in (getattr(m, c) for c in m.fmt.columns)]
            f.write(", ".join([m.get_type(), *vals]) + "\n")
    r.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--clock", choices=("wall", "cpu"), default="wall",
                    help="wall time (default) or the process's CPU time (all threads)")
    ap.add_argument("--logs", type=Path, default=Path(os.environ.get("PERCHLINK_SHARED_LOGS")
                                                      or ROOT.parent / "shared" / "logs"))
    a = ap.parse_args()
    global CLOCK
    CLOCK = time.perf_counter if a.clock == "wall" else time.process_time
    tmp = Path(tempfile.mkdtemp(prefix="bench-import-"))
    files = list(a.files)
    if not files:
        if not a.logs.is_dir():
            print(f"no logs: {a.logs} does not exist (pass files or --logs DIR)", file=sys.stderr)
            return 2
        files = sorted(p for p in a.logs.iterdir() if p.suffix.lower() in (".bin", ".ulg", ".log"))
        bins = [p for p in files if p.suffix.lower() == ".bin"]
        if bins:
            txt = tmp / (bins[-1].stem + ".log")
            make_text_log(bins[-1], txt)
            files.append(txt)
    print(f"{'file':40s} {'format':15s} {'messages':>9s} {'reader s':>9s} {'reader msg/s':>12s} "
          f"{'import s':>9s} {'import msg/s':>12s} {'ratio':>6s} {'read s':>8s} {'encode s':>9s} {'writer s':>9s} "
          f"{'floor':>6s}")
    worst = 0.0
    for p in files:
        fmt = detect_format(p)
        if fmt == "ulog":
            t_r, n = best(lambda p=p: read_ulog(p), a.repeat)
            t_own, n_own = best(lambda p=p: read_ulog_own(p), a.repeat)
            if n_own != n:
                print(f"{p.name}: perchlink's ULog read has {n_own} messages, pyulog {n}", file=sys.stderr)
                return 1
        elif fmt in ("dataflash_bin", "dataflash_text"):
            t_r, n = best(lambda p=p, f=fmt: read_dataflash(p, f == "dataflash_text"), a.repeat)
            t_own = t_r
        else:
            continue
        out = tmp / (p.name + ".mcap")
        t_i, res = best(lambda p=p, out=out: convert.import_log(p, out), a.repeat)
        ratio = t_i / t_r
        worst = max(worst, ratio)
        t_w = min(write_only(out, fmt == "ulog") for _ in range(a.repeat))
        t_e = min(encode_ulog(p) for _ in range(a.repeat)) if fmt == "ulog" else 0.0
        print(f"{p.name[:40]:40s} {fmt:15s} {n:9d} {t_r:9.3f} {n / t_r:12.0f} {t_i:9.3f} "
              f"{res['messages'] / t_i:12.0f} {ratio:6.2f} {t_own:8.3f} {t_e:9.3f} {t_w:9.3f} "
              f"{(t_own + t_e + t_w) / t_r:6.2f}")
    print(f"\nworst ratio import / reader: {worst:.2f} (goal <= 1.5; clock: {a.clock})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
