"""Remake (or check) the reference recordings in recordings/.

    python scripts/make_recordings.py            # write recordings/{cruise,perch,pitch_up,doublet}.mcap
    python scripts/make_recordings.py --check    # remake in a temporary folder and compare (exit 1 if not equal)

What they are and how they are made: perchlink/viz/recordings.py (and docs/viz.md).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from perchlink.viz import recordings as R  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(ROOT / "recordings"), help="folder to write (default: recordings/)")
    ap.add_argument("--check", action="store_true", help="remake in a temporary folder and compare with --out")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if not args.check:
        R.make(out)
        info = [R.describe(out / f"{s.scenario}.mcap") for s in R.SPECS]
        if args.json:
            print(json.dumps(info, indent=2))
        else:
            for i in info:
                print(f"{out / i['file']}: {i['bytes'] / 1e6:.2f} MB, {i['duration_s']:.1f} s, "
                      f"{sum(i['topics'].values())} messages")
        return 0
    with tempfile.TemporaryDirectory(prefix="perchlink-recordings-") as d:
        R.make(d)
        diffs = []
        for s in R.SPECS:
            name = f"{s.scenario}.mcap"
            if not (out / name).is_file():
                diffs.append(f"{name}: missing in {out}")
                continue
            diffs += R.compare(out / name, Path(d) / name)
    if args.json:
        print(json.dumps({"equal": not diffs, "differences": diffs}, indent=2))
    else:
        print("recordings reproduced" if not diffs else "\n".join(diffs))
    return 0 if not diffs else 1


if __name__ == "__main__":
    raise SystemExit(main())
