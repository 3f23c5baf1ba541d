"""Fly the paper's perching initiation and the pitch-up under a real ArduPlane SITL (JSON backend) and
keep both sides' logs: the physics truth (MCAP) and ArduPlane's DataFlash log (.BIN).

    python scripts/ardupilot_perch.py OUT_DIR [--speedup 1000] [--kind perch|pitch_up|both]

Needs ArduPlane ($ARDUPLANE_BIN or ../shared/ardupilot/arduplane). Then, for the closed loop:

    perchlink log import OUT_DIR/perch.BIN -o OUT_DIR/perch_bin.mcap
    perchlink view OUT_DIR/perch_bin.mcap --aircraft ares_c
    perchlink compare --aircraft ares_c OUT_DIR/perch_bin.mcap
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from perchlink.dynamics import load_model  # noqa: E402
from perchlink.sitl.ardupilot_flights import perch_flight  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--speedup", type=float, default=1000.0)
    ap.add_argument("--kind", choices=("perch", "pitch_up", "both"), default="both")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    model = load_model()
    for kind in ("perch", "pitch_up") if args.kind == "both" else (args.kind,):
        r = perch_flight(model, out / "work", kind=kind, speedup=args.speedup)
        print(r["summary"])
        if r["dataflash"]:
            shutil.copy(r["dataflash"], out / f"{kind}.BIN")
        shutil.copy(r["truth"], out / f"{kind}_truth.mcap")
        (out / f"{kind}.json").write_text(json.dumps({k: v for k, v in r.items() if k != "statustexts"}, indent=1))
        print(f"  -> {out / (kind + '.BIN')}, {out / (kind + '_truth.mcap')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
