"""Import speed: ``perchlink log import`` against the source readers alone, on the same files, and against
the landed import in the same run.

    python benchmarks/bench_import.py [--repeat N] [--rounds R] [--clock wall|cpu] [--landed REF|none]
                                      [--logs DIR] [FILE ...]

For each log (default: the DataFlash and ULog files in ``../shared/logs`` or ``$PERCHLINK_SHARED_LOGS``;
a DataFlash text log is made from the last binary log, as the tests do) prints messages/s of

* the source reader alone: pyulog's ``ULog(path)`` load; pymavlink's ``DFReader_binary`` /
  ``DFReader_text`` iterating every message and touching every field (``getattr`` of each column);
* perchlink's import (read + convert + write the MCAP file, with the Foxglove topics), into a file
  that does not exist yet (as a user's import; overwriting a file costs the file system extra);
* the landed import (``--landed``, default the commit before the issue-11 speed work, unpacked with
  ``benchmarks/landed.py``) on the same file, run in a child process (two versions of a package cannot
  share one); rounds alternate between the two trees so that both see the same machine load;

and the ratios import / reader (goal <= 1.5) and this import / landed import. Every time is the best of
``--repeat`` runs per round, then the best over ``--rounds`` rounds. ``--clock cpu`` times the CPU the
process spends (all threads: the chunk compression and the file hash run on worker threads) instead of
wall time: steadier on a loaded machine, and the ratio then counts the compression the wall clock hides
on a second core.

The last columns say where the ULog import's time goes (this tree, best of ``--repeat``): ``read`` =
:func:`perchlink.recording.ulog.read_ulog` (pyulog for the definitions, numpy for the data section);
``encode`` = the JSON encoding of every topic (``ulog.encode_rows``); ``writer`` = perchlink's MCAP
writer (``mcap_bulk.ChunkWriter.add_messages``, zstd level 1) writing those encoded messages again;
``floor`` = (read + encode + writer) / reader: what the import cannot beat with these JSON messages.
For DataFlash the reader is pymavlink itself and the encoding is interleaved with it (not timed apart).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from landed import landed_tree, run_in  # noqa: E402

from perchlink.recording import convert  # noqa: E402
from perchlink.recording.formats import detect_format  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
#: The landed import the ratio is taken against: the last commit before the issue-11 import speed work.
LANDED = "9ae6e5e"
CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}

#: The import timed in a tree (run with that tree first on the path): best of ``repeat`` per file, as JSON.
CHILD = r"""
import json, os, sys, time
from perchlink.recording import convert
clock = {"wall": time.perf_counter, "cpu": time.process_time}[sys.argv[1]]
repeat, out_dir, files = int(sys.argv[2]), sys.argv[3], sys.argv[4:]
res = {}
for f in files:
    out = os.path.join(out_dir, "landed.mcap")
    best = float("inf")
    for _ in range(repeat):
        if os.path.exists(out):
            os.unlink(out)
        t0 = clock()
        convert.import_log(f, out)
        best = min(best, clock() - t0)
    res[f] = best
print(json.dumps(res))
"""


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


def read_ulog_own(path: Path) -> int:
    from perchlink.recording.ulog import read_ulog

    u = read_ulog(path.read_bytes())
    return sum(len(d.data["timestamp"]) for d in u.data_list)


def best(fn, repeat: int, clock, before=None) -> tuple[float, object]:
    t_best, out = float("inf"), None
    for _ in range(repeat):
        if before is not None:
            before()
        t0 = clock()
        out = fn()
        t_best = min(t_best, clock() - t0)
    return t_best, out


def write_only(mcap_path: Path, clock) -> float:
    """Seconds perchlink's MCAP writer alone takes to write the messages of ``mcap_path`` again (one
    ``add_messages`` call, zstd level 1, as the ULog import)."""
    import io

    import numpy as np

    from perchlink.recording import read_log
    from perchlink.recording.mcap_bulk import ChunkWriter

    log = read_log(mcap_path)
    recs = [(cid, seq, lt, pt, bytes(d)) for cid, seq, lt, pt, d in log.iter_records()]
    f = io.BytesIO()
    w = ChunkWriter(f, chunk_size=1 << 20, compression="zstd", level=1)
    w.start()
    ids = {}
    for cid, ch in log.channels.items():
        sid = w.register_schema(f"s{cid}", "jsonschema", b"{}")
        ids[cid] = w.register_channel(ch.topic, ch.message_encoding, sid)
    cols = [np.array([r[i] for r in recs], dtype=np.uint64) for i in range(4)]
    cols[0] = np.array([ids[c] for c in cols[0].tolist()], dtype=np.uint16)
    datas = [r[4] for r in recs]
    t0 = clock()
    w.add_messages(cols[0], cols[1], cols[2], cols[3], datas)
    w.finish()
    return clock() - t0


def encode_ulog(path: Path, clock) -> float:
    """Seconds the ULog import's JSON encoding alone takes (every topic of the arrays read)."""
    from perchlink.recording.ulog import encode_rows, read_ulog

    u = read_ulog(path.read_bytes())
    t0 = clock()
    for d in u.data_list:
        names = [f.field_name for f in d.field_data]
        encode_rows(names, [d.data[k] for k in names])
    return clock() - t0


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
    ap.add_argument("--repeat", type=int, default=5, help="runs per round (the best is kept)")
    ap.add_argument("--rounds", type=int, default=2, help="rounds, alternating this tree and the landed one")
    ap.add_argument("--clock", choices=tuple(CLOCKS), default="wall",
                    help="wall time (default) or the process's CPU time (all threads)")
    ap.add_argument("--landed", default=LANDED, help=f"git ref of the landed import (default {LANDED}; 'none': skip)")
    ap.add_argument("--logs", type=Path, default=Path(os.environ.get("PERCHLINK_SHARED_LOGS")
                                                      or ROOT.parent / "shared" / "logs"))
    a = ap.parse_args()
    clock = CLOCKS[a.clock]
    tmp = Path(tempfile.mkdtemp(prefix="bench-import-"))
    files = [p.resolve() for p in a.files]
    if not files:
        if not a.logs.is_dir():
            print(f"no logs: {a.logs} does not exist (pass files or --logs DIR)", file=sys.stderr)
            return 2
        files = sorted(p.resolve() for p in a.logs.iterdir() if p.suffix.lower() in (".bin", ".ulg", ".log"))
        bins = [p for p in files if p.suffix.lower() == ".bin"]
        if bins:
            txt = tmp / (bins[-1].stem + ".log")
            make_text_log(bins[-1], txt)
            files.append(txt)
    fmts = {p: detect_format(p) for p in files}
    files = [p for p in files if fmts[p] in ("ulog", "dataflash_bin", "dataflash_text")]
    tree = None if a.landed.lower() == "none" else landed_tree(a.landed, str(tmp))
    load = " ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"clock: {a.clock}; best of {a.repeat} runs x {a.rounds} rounds; load average {load}; "
          f"landed import: {a.landed}")

    reader: dict[Path, float] = {}
    count: dict[Path, int] = {}
    mine: dict[Path, float] = {}
    landed: dict[Path, float] = {}
    res_of: dict[Path, dict] = {}
    out = tmp / "import.mcap"

    def fresh() -> None:
        if out.exists():
            out.unlink()

    for _r in range(a.rounds):
        if tree is not None:
            got = json.loads(run_in(tree, CHILD, [a.clock, str(a.repeat), str(tmp), *map(str, files)]))
            for p in files:
                landed[p] = min(landed.get(p, float("inf")), got[str(p)])
        for p in files:
            fmt = fmts[p]
            if fmt == "ulog":
                t_r, n = best(lambda p=p: read_ulog(p), a.repeat, clock)
            else:
                t_r, n = best(lambda p=p, f=fmt: read_dataflash(p, f == "dataflash_text"), a.repeat, clock)
            reader[p] = min(reader.get(p, float("inf")), t_r)
            count[p] = n
            t_i, res = best(lambda p=p: convert.import_log(p, out), a.repeat, clock, before=fresh)
            mine[p] = min(mine.get(p, float("inf")), t_i)
            res_of[p] = res

    print(f"{'file':36s} {'format':14s} {'messages':>8s} {'reader s':>8s} {'reader msg/s':>12s} {'import s':>8s} "
          f"{'import msg/s':>12s} {'ratio':>5s} {'landed s':>8s} {'vs landed':>9s} | {'read s':>7s} "
          f"{'encode s':>8s} {'writer s':>8s} {'floor':>5s}")
    worst = 0.0
    for p in files:
        fmt = fmts[p]
        t_r, n, t_i, res = reader[p], count[p], mine[p], res_of[p]
        if res["messages"] != n:
            print(f"{p.name}: the import has {res['messages']} messages, the reader {n}", file=sys.stderr)
            return 1
        ratio = t_i / t_r
        worst = max(worst, ratio)
        t_l = landed.get(p)
        lcols = f"{t_l:8.3f} {t_i / t_l:9.2f}" if t_l else f"{'-':>8s} {'-':>9s}"
        if fmt == "ulog":
            t_own, n_own = best(lambda p=p: read_ulog_own(p), a.repeat, clock)
            if n_own != n:
                print(f"{p.name}: perchlink's ULog read has {n_own} messages, pyulog {n}", file=sys.stderr)
                return 1
            fresh()
            convert.import_log(p, out)
            t_e = min(encode_ulog(p, clock) for _ in range(a.repeat))
            t_w = min(write_only(out, clock) for _ in range(a.repeat))
            floor = f"{t_own:7.3f} {t_e:8.3f} {t_w:8.3f} {(t_own + t_e + t_w) / t_r:5.2f}"
        else:
            floor = f"{'-':>7s} {'-':>8s} {'-':>8s} {'-':>5s}"
        print(f"{p.name[:36]:36s} {fmt:14s} {n:8d} {t_r:8.3f} {n / t_r:12.0f} {t_i:8.3f} "
              f"{res['messages'] / t_i:12.0f} {ratio:5.2f} {lcols} | {floor}")
    print(f"\nworst ratio import / reader: {worst:.2f} (goal <= 1.5; clock: {a.clock})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
