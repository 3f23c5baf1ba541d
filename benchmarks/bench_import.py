"""Import speed: ``perchlink log import`` against the source readers alone, on the same files, and against
the landed import in the same run.

    python benchmarks/bench_import.py [--repeat N] [--rounds R] [--landed REF|none] [--instructions]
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

each timed two ways in the same runs: wall time (what the issue's messages/s are) and CPU time of the
process, its threads (chunk compression, the file hash) and any child processes, and the ratios
import / reader (goal <= 1.5) for both. Every time is the best of ``--repeat`` runs per round, then
the best over ``--rounds`` rounds; the load average is printed before and after (the machine may be
shared: wall time is then noisy, CPU time less so).
``--instructions`` also counts the instructions (valgrind's callgrind) of one warm run of the reader
and of the import, all threads and the main thread alone (a process doing it twice minus one doing it
once: the imports' start-up and first-call costs cancel); slow (minutes).

The last columns say where the ULog import's CPU time goes (this tree, best of ``--repeat``):
``read`` = :func:`perchlink.recording.ulog.read_ulog` (pyulog for the definitions, numpy for the data
section); ``encode`` = the JSON encoding of every topic (``ulog.encode_rows``); ``writer`` = perchlink's MCAP writer
(``mcap_bulk.ChunkWriter.add_messages``, zstd level 1) writing those encoded messages again;
``floor`` = (read + encode + writer) / reader: what the import cannot beat with these JSON messages.
For DataFlash the reader is pymavlink itself and the encoding is interleaved with it (not timed apart).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shutil
import subprocess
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


def cpu_clock() -> float:
    """CPU seconds of this process (all its threads) and of its waited-for child processes."""
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ch.ru_utime + ch.ru_stime


#: The import timed in a tree (run with that tree first on the path): best wall and CPU of ``repeat``
#: per file, as JSON.
CHILD = r"""
import json, os, resource, sys, time
from perchlink.recording import convert
def cpu():
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ch.ru_utime + ch.ru_stime
repeat, out_dir, files = int(sys.argv[1]), sys.argv[2], sys.argv[3:]
res = {}
for f in files:
    out = os.path.join(out_dir, "landed.mcap")
    wall = cpu_s = float("inf")
    for _ in range(repeat):
        if os.path.exists(out):
            os.unlink(out)
        t0, c0 = time.perf_counter(), cpu()
        convert.import_log(f, out)
        wall, cpu_s = min(wall, time.perf_counter() - t0), min(cpu_s, cpu() - c0)
    res[f] = [wall, cpu_s]
print(json.dumps(res))
"""

#: One process of an instruction count: the reader or the import of one file, ``k`` times.
COUNT = r"""
import os, sys
what, fmt, path, out, k = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5])
sys.path.insert(0, sys.argv[6])
import bench_import as B
from pathlib import Path
from perchlink.recording import convert
for _ in range(k):
    if what == "reader":
        B.read_ulog(Path(path)) if fmt == "ulog" else B.read_dataflash(Path(path), fmt == "dataflash_text")
    else:
        if os.path.exists(out):
            os.unlink(out)
        convert.import_log(path, out)
"""


def instructions(what: str, fmt: str, path: Path, tmp: Path) -> dict | None:
    """Instructions of one warm run of the reader or the import, from callgrind: a process doing it
    twice minus one doing it once; ``total``: all threads, ``main``: the main thread
    alone (the chunk compression and the file hash run on others). None without valgrind."""
    vg = shutil.which("valgrind")
    if vg is None:
        return None
    got: dict = {"total": [], "main": []}
    for k in (1, 2):
        out = tmp / f"cg-{what}-{k}"
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir()
        p = subprocess.Popen([vg, "--tool=callgrind", "--separate-threads=yes", f"--callgrind-out-file={out}/cg.%p",
                              sys.executable, "-c", COUNT, what, fmt, str(path), str(tmp / "count.mcap"), str(k),
                              str(Path(__file__).parent)],
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                             env=dict(os.environ, PYTHONHASHSEED="0"), cwd=str(ROOT))
        _o, err = p.communicate()
        if p.returncode != 0:
            print(err[-2000:], file=sys.stderr)
            return None
        per = {}  # thread -> instructions, of this process only (a library's fork before an exec writes its own)
        for f in out.iterdir():
            m = re.fullmatch(rf"cg\.{p.pid}-(\d+)", f.name)
            if m:
                t = re.search(r"^(?:totals|summary): (\d+)", f.read_text(errors="replace"), re.M)
                per[int(m.group(1))] = int(t.group(1)) if t else 0
        got["total"].append(sum(per.values()))
        got["main"].append(per.get(1, 0))
    return {kk: v[1] - v[0] for kk, v in got.items()}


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


def best(fn, repeat: int, before=None) -> tuple[float, float, object]:
    """Best wall and best CPU seconds of ``repeat`` runs of ``fn``, and its result."""
    wall = cpu = float("inf")
    out = None
    for _ in range(repeat):
        if before is not None:
            before()
        t0, c0 = time.perf_counter(), cpu_clock()
        out = fn()
        wall, cpu = min(wall, time.perf_counter() - t0), min(cpu, cpu_clock() - c0)
    return wall, cpu, out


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
    ap.add_argument("--landed", default=LANDED, help=f"git ref of the landed import (default {LANDED}; 'none': skip)")
    ap.add_argument("--instructions", action="store_true",
                    help="also count instructions with valgrind (callgrind; minutes)")
    ap.add_argument("--logs", type=Path, default=Path(os.environ.get("PERCHLINK_SHARED_LOGS")
                                                      or ROOT.parent / "shared" / "logs"))
    a = ap.parse_args()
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
    load0 = " ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"best of {a.repeat} runs x {a.rounds} rounds; {os.cpu_count()} cores; load average (1, 5, 15 min) "
          f"before: {load0}; landed import: {a.landed}")

    reader: dict[Path, list[float]] = {}
    count: dict[Path, int] = {}
    mine: dict[Path, list[float]] = {}
    landed: dict[Path, list[float]] = {}
    res_of: dict[Path, dict] = {}
    out = tmp / "import.mcap"

    def fresh() -> None:
        if out.exists():
            out.unlink()

    def keep(d: dict, p: Path, wall: float, cpu: float) -> None:
        old = d.get(p, [float("inf"), float("inf")])
        d[p] = [min(old[0], wall), min(old[1], cpu)]

    for _r in range(a.rounds):
        if tree is not None:
            got = json.loads(run_in(tree, CHILD, [str(a.repeat), str(tmp), *map(str, files)]))
            for p in files:
                keep(landed, p, *got[str(p)])
        for p in files:
            fmt = fmts[p]
            if fmt == "ulog":
                w, c, n = best(lambda p=p: read_ulog(p), a.repeat)
            else:
                w, c, n = best(lambda p=p, f=fmt: read_dataflash(p, f == "dataflash_text"), a.repeat)
            keep(reader, p, w, c)
            count[p] = n
            w, c, res = best(lambda p=p: convert.import_log(p, out), a.repeat, before=fresh)
            keep(mine, p, w, c)
            res_of[p] = res

    print(f"{'file':34s} {'format':14s} {'messages':>8s} | {'reader s':>8s} {'msg/s':>7s} {'import s':>8s} "
          f"{'msg/s':>7s} {'ratio':>5s} | {'reader':>6s} {'import':>6s} {'ratio':>5s} | {'landed':>6s} "
          f"{'/landed':>7s} | {'read':>5s} {'encode':>6s} {'writer':>6s} {'floor':>5s}")
    print(f"{'':34s} {'':14s} {'':8s} | {'wall time':^40s} | {'CPU s (all threads, children)':^20s} | "
          f"{'wall':^14s} | {'CPU s, this tree':^26s}")
    worst = [0.0, 0.0]
    counts = {}
    for p in files:
        fmt = fmts[p]
        (rw, rc), n, (iw, ic), res = reader[p], count[p], mine[p], res_of[p]
        if res["messages"] != n:
            print(f"{p.name}: the import has {res['messages']} messages, the reader {n}", file=sys.stderr)
            return 1
        worst = [max(worst[0], iw / rw), max(worst[1], ic / rc)]
        lw = landed.get(p)
        lcols = f"{lw[0]:6.3f} {iw / lw[0]:7.2f}" if lw else f"{'-':>6s} {'-':>7s}"
        if fmt == "ulog":
            _w, t_own, n_own = best(lambda p=p: read_ulog_own(p), a.repeat)
            if n_own != n:
                print(f"{p.name}: perchlink's ULog read has {n_own} messages, pyulog {n}", file=sys.stderr)
                return 1
            fresh()
            convert.import_log(p, out)
            t_e = min(encode_ulog(p, cpu_clock) for _ in range(a.repeat))
            t_w = min(write_only(out, cpu_clock) for _ in range(a.repeat))
            floor = f"{t_own:5.3f} {t_e:6.3f} {t_w:6.3f} {(t_own + t_e + t_w) / rc:5.2f}"
        else:
            floor = f"{'-':>5s} {'-':>6s} {'-':>6s} {'-':>5s}"
        print(f"{p.name[:34]:34s} {fmt:14s} {n:8d} | {rw:8.3f} {n / rw:7.0f} {iw:8.3f} {n / iw:7.0f} "
              f"{iw / rw:5.2f} | {rc:6.3f} {ic:6.3f} {ic / rc:5.2f} | {lcols} | {floor}")
        if a.instructions:
            counts[p] = (instructions("reader", fmt, p, tmp), instructions("import", fmt, p, tmp))
    load1 = " ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"\nworst ratio import / reader: wall {worst[0]:.2f}, CPU {worst[1]:.2f} (goal <= 1.5); "
          f"load average after: {load1}")
    for p, (r, i) in counts.items():
        if r and i:
            print(f"instructions, one warm run: {p.name}: reader {r['total'] / 1e6:.0f} M; import "
                  f"{i['total'] / 1e6:.0f} M in all (ratio {i['total'] / r['total']:.2f}), "
                  f"{i['main'] / 1e6:.0f} M on its main thread (ratio {i['main'] / r['total']:.2f})")
        else:
            print(f"instructions: {p.name}: not counted (valgrind missing or failed)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
