"""A picture of what Foxglove's 3-D panel draws from a recording's Foxglove topics (not a screenshot).

    python scripts/render_foxglove_preview.py RUN.mcap OUT.png [--times T1,T2,T3]

Reads ``/foxglove/aircraft`` (SceneUpdate) and the ``/foxglove/transforms*`` topics with the mcap
library's reader, composes each entity's frame to ``world`` at the given log times (the latest
transforms at or before each; default: start, middle and end) and draws the triangles and lines with
matplotlib, in body axes at each time, side by side.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def _qmat(q: dict) -> np.ndarray:
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def read(path: str):
    from mcap.reader import make_reader

    scene, tfs = None, []
    with open(path, "rb") as f:
        for _s, ch, msg in make_reader(f).iter_messages(topics=["/foxglove/aircraft", "/foxglove/transforms",
                                                                "/foxglove/transforms/parts"]):
            d = json.loads(msg.data)
            if ch.topic == "/foxglove/aircraft":
                scene = d
            else:
                for t in d["transforms"]:
                    tfs.append((t["timestamp"]["sec"] + 1e-9 * t["timestamp"]["nsec"], t))
    if scene is None:
        sys.exit(f"{path}: no /foxglove/aircraft scene (recorded without an aircraft, or --no-foxglove)")
    tfs.sort(key=lambda x: x[0])
    return scene, tfs


def frames_at(tfs, t: float) -> dict[str, dict]:
    out = {}
    for ts, tr in tfs:
        if ts > t + 1e-9:
            break
        out[tr["child_frame_id"]] = tr
    return out


def to_frame(frame: str, tf: dict, pts: np.ndarray, stop: str) -> np.ndarray:
    while frame != stop:
        t = tf[frame]
        tr = t["translation"]
        pts = pts @ _qmat(t["rotation"]).T + np.array([tr["x"], tr["y"], tr["z"]])
        frame = t["parent_frame_id"]
    return pts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mcap")
    ap.add_argument("out")
    ap.add_argument("--times", default=None, help="comma-separated log times (s)")
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    scene, tfs = read(args.mcap)
    t_all = [t for t, _ in tfs]
    times = ([float(x) for x in args.times.split(",")] if args.times
             else [t_all[0], 0.5 * (t_all[0] + t_all[-1]), t_all[-1]])
    fig = plt.figure(figsize=(4.6 * len(times), 3.6))
    for i, t in enumerate(times):
        tf = frames_at(tfs, t)
        ax = fig.add_subplot(1, len(times), i + 1, projection="3d")
        for e in scene["entities"]:
            for tri in e["triangles"]:
                p = np.array([[q["x"], q["y"], q["z"]] for q in tri["points"]])
                # body axes (x forward, y right, z down) turned for the plot: up is up
                p = to_frame(e["frame_id"], tf, p, "body") * np.array([1.0, -1.0, -1.0])
                idx = np.array(tri["indices"]).reshape(-1, 3)
                c = tri["color"]
                ax.add_collection3d(Poly3DCollection(p[idx], facecolor=(c["r"], c["g"], c["b"], 0.9),
                                                     edgecolor=(0, 0, 0, 0.25), linewidths=0.3))
            for ln in e["lines"]:
                p = np.array([[q["x"], q["y"], q["z"]] for q in ln["points"]])
                p = to_frame(e["frame_id"], tf, p, "body") * np.array([1.0, -1.0, -1.0])
                ax.plot(p[:, 0], p[:, 1], p[:, 2], color="k", lw=2)
        ax.set_xlim(-0.9, 0.5)
        ax.set_ylim(-1.05, 1.05)
        ax.set_zlim(-0.7, 0.7)
        ax.set_box_aspect((1.4, 2.1, 1.4), zoom=1.9)
        ax.view_init(elev=18, azim=-125)
        ax.set_axis_off()
        ax.set_title(f"t = {t:.1f} s", fontsize=10)
    fig.suptitle(f"{args.mcap.rsplit('/', 1)[-1]}: the aircraft as the Foxglove topics draw it "
                 "(matplotlib rendering of /foxglove/aircraft + /foxglove/transforms*)", fontsize=9)
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out} (times {', '.join(f'{t:.2f}' for t in times)} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
