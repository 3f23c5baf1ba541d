"""The paper's perching initiation flown by a real ArduPlane: a ground station morphs the ARES-C
through ArduPlane (MAV_CMD_DO_SET_SERVO on the morph channels) while ArduPlane holds altitude in AUTO
on a straight track north;
and the pitch-up without morphing for contrast (airspeed target only).

::

    from perchlink.sitl.ardupilot_flights import perch_flight
    r = perch_flight(model, "out/perch", kind="perch")      # or kind="pitch_up"
    print(r["summary"], r["dataflash"])

Both flights follow the perch scenario's path (sim/scenarios/perch.toml): over ``ramp_s`` seconds the
fuselage angle of attack goes 0 -> 5 deg; for ``perch`` the outer wings go to -5 deg, the boom to -60
deg and the tail to -68 deg on the boom at the same time. The ground station gives ArduPlane the path's
trim airspeed as its target (MAV_CMD_DO_CHANGE_SPEED, equivalent airspeed), and for ``perch`` the
morph positions as DO_SET_SERVO PWM (steps of ``ramp_s / steps``); ArduPlane flies the elevator and
throttle. The paper's point: along the morphing path the aircraft slows with its ruddervator near
the cruise setting, while the pitch-up needs a large elevator change.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..dynamics.trim import trim
from .ardupilot import DEFAULT_PORT, RHO0, SHIPPED_DIR, JsonBackend, load_servo_map
from .arduplane import ArduPlane, find_arduplane, free_instance, straight_mission

MAV_CMD_DO_CHANGE_SPEED = 178

PERCH_END = {"iota": -5.0, "theta_b": -60.0, "theta_t": -68.0}  # deg, sim/scenarios/perch.toml
ALPHA_END_DEG = 5.0
MAP = SHIPPED_DIR / "ares_c_servos.toml"
PARM = SHIPPED_DIR / "ares_c.parm"


def path_trims(model, kind: str, n: int) -> list:
    """n + 1 level trims along the path (alpha 0 -> 5 deg; morph as well for ``perch``)."""
    out = []
    for k in range(n + 1):
        f = k / n
        cfg = {a: math.radians(f * v) for a, v in PERCH_END.items()} if kind == "perch" else {}
        tp = trim(model, math.radians(f * ALPHA_END_DEG), cfg)
        if not tp.trimmable:
            raise RuntimeError(f"{kind} path: no trim at step {k} ({tp.status})")
        out.append(tp)
    return out


def perch_flight(model, workdir: str | Path, *, kind: str = "perch", speedup: float = 1000.0, lead_s: float = 40.0,
                 ramp_s: float = 20.0, hold_s: float = 40.0, steps: int = 40) -> dict:
    """Fly one maneuver (``kind``: ``perch`` or ``pitch_up``) and return its numbers, the truth log
    (MCAP) and ArduPlane's DataFlash log paths."""
    if kind not in ("perch", "pitch_up"):
        raise ValueError("kind is 'perch' or 'pitch_up'")
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    trims = path_trims(model, kind, steps)
    smap = load_servo_map(MAP, model.aircraft)
    ch = {a: smap.for_actuator(a)[0] for a in PERCH_END}
    binary = find_arduplane()
    plane = binary.with_name("plane.parm")
    defaults = ([plane] if plane.is_file() else []) + [PARM]
    inst = free_instance(1)
    be = JsonBackend(model, port=DEFAULT_PORT + 10 * inst, servo_map=smap, log=workdir / f"{kind}_truth.mcap")
    marks: dict[str, float] = {}
    with be.background(wall_timeout=600):
        with ArduPlane(workdir / f"{kind}_arduplane", speedup=speedup, instance=inst, defaults=defaults) as ap:
            ap.wait_ready(120, streams_hz=2)
            eas = [tp.V * math.sqrt(model.env.density(-be.altitude0) / RHO0) for tp in trims]
            ap.upload_mission(straight_mission(ap.home, [(300, be.altitude0), (200000, be.altitude0)]))
            ap.air_start(int(round(1000 + 1000 * trims[0].throttle)), settle_s=5.0)
            ap.set_mode("AUTO")
            ap.rc_override(None)
            ap.run_for(lead_s)
            marks["start"] = be.core.t
            alt0 = -be.core.y[5]
            dt = ramp_s / steps
            for k in range(1, steps + 1):
                r = ap.command(MAV_CMD_DO_CHANGE_SPEED, 0, eas[k], -1)
                if r != 0:
                    raise RuntimeError(f"ArduPlane refused DO_CHANGE_SPEED {eas[k]:.2f} m/s (result {r})")
                if kind == "perch":  # the three morph channels together (one round trip)
                    res = ap.set_servos({c.channel: c.pwm(trims[k].config[a]) for a, c in ch.items()})
                    if any(r != 0 for r in res):
                        raise RuntimeError(f"ArduPlane refused DO_SET_SERVO (results {res})")
                ap.run_for(dt)
            marks["ramp_end"] = be.core.t
            ap.run_for(hold_s)
            marks["end"] = be.core.t
            texts = list(ap.statustexts)
        dataflash = ap.newest_log()
    from ..recording.reader import read_log

    rows = [p for _, _, p in read_log(be.log_path).iter_messages("/sim/state")] if be.log_path else []
    tr = {k: np.array([r[k] for r in rows], float) for k in ("t", "altitude", "V", "alpha", "delta_e", "throttle",
                                                              "q", "iota", "theta_b", "theta_t")}

    def win(t0, t1):
        m = (tr["t"] >= t0) & (tr["t"] <= t1)
        return {k: v[m] for k, v in tr.items()}

    before = win(marks["start"] - 10.0, marks["start"])
    after = win(marks["end"] - 15.0, marks["end"])
    during = win(marks["start"], marks["end"])
    deg = math.degrees
    res = {
        "kind": kind, "speedup": speedup, "marks": marks, "altitude0": alt0,
        "V_before": float(before["V"].mean()), "V_after": float(after["V"].mean()),
        "V_trim_end": trims[-1].V, "alpha_after_deg": deg(float(after["alpha"].mean())),
        "delta_e_before_deg": deg(float(before["delta_e"].mean())),
        "delta_e_after_deg": deg(float(after["delta_e"].mean())),
        "delta_e_trim_start_deg": deg(trims[0].delta_e), "delta_e_trim_end_deg": deg(trims[-1].delta_e),
        "delta_e_range_deg": (deg(float(during["delta_e"].min())), deg(float(during["delta_e"].max()))),
        "throttle_before": float(before["throttle"].mean()), "throttle_after": float(after["throttle"].mean()),
        "altitude_dev_max": float(np.abs(during["altitude"] - alt0).max()),
        "alpha_max_deg": deg(float(during["alpha"].max())), "q_max_deg_s": deg(float(np.abs(during["q"]).max())),
        "morph_end_deg": {a: deg(float(after[a][-1])) for a in PERCH_END},
        "halted": be.stats.halted, "bad_packets": be.stats.bad_packets, "statustexts": texts[-10:],
        "truth": str(be.log_path), "dataflash": str(dataflash) if dataflash else None,
    }
    res["summary"] = (
        f"{kind}: V {res['V_before']:.2f} -> {res['V_after']:.2f} m/s (path trim {res['V_trim_end']:.2f}), alpha "
        f"{res['alpha_after_deg']:.2f} deg; ruddervator {res['delta_e_before_deg']:.2f} -> "
        f"{res['delta_e_after_deg']:.2f} deg (trims {res['delta_e_trim_start_deg']:.2f} -> "
        f"{res['delta_e_trim_end_deg']:.2f}; range "
        f"{res['delta_e_range_deg'][0]:.2f}..{res['delta_e_range_deg'][1]:.2f}); throttle "
        f"{res['throttle_before']:.3f} -> {res['throttle_after']:.3f}; altitude within {res['altitude_dev_max']:.2f} m "
        f"of {alt0:.1f} m; max alpha {res['alpha_max_deg']:.2f} deg, max |q| {res['q_max_deg_s']:.2f} deg/s; morph "
        + ", ".join(f"{a} {v:.1f}" for a, v in res["morph_end_deg"].items()))
    return res


__all__ = ["perch_flight", "path_trims", "PERCH_END"]
