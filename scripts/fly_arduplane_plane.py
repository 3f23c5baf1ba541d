"""Fly ArduPilot's own SITL plane (``arduplane --model plane``: ArduPilot's physics, not perchlink's) to
get a third-party DataFlash log of an aircraft with a known model (sim/aircraft/ardupilot_sitl_plane.toml):

1. ground start, FBWA take-off (as ArduPilot's autotest does it), climb;
2. FBWB straight and level at a target airspeed: the cruise trim segment (throttle and elevator
   settle; ArduPilot's SIM message is the truth);
3. MANUAL at the cruise trim (RC2/RC3 set to the servo outputs FBWB held, through MANUAL's
   RC-to-servo gain measured on the ground): an open-loop trim segment, then elevator doublets
   (the short period), then an elevator pulse and a long free response (the phugoid). The wings
   stay level open-loop here (roll drifted < 0.5 deg in 6 s); beyond +-10 deg FBWB levels them.

SITL settings: SIM_SERVO_SPEED 0 (no servo lag to mask the short period), SCHED_LOOP_RATE 400 and
LOG_BITMASK 1114111 (ATT/IMU/SIM at the loop rate), no EKF (AHRS_EKF_TYPE 10, EK2/EK3 off: no XKF
streams for the logger to drop), failsafes and arming checks off. The log stays outside the
repository (``--out DIR``; ArduPlane writes DIR/logs/0000000N.BIN).

    python scripts/fly_arduplane_plane.py --out /tmp/apflight [--speedup 4] [--also-json-physics] [--json]

prints the log path and the schedule (sim-time windows of the cruise segment and of each doublet).
Needs the ArduPlane SITL binary ($ARDUPLANE_BIN or ../shared/ardupilot/arduplane).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from perchlink.sitl.arduplane import ArduPlane  # noqa: E402

#: SITL parameters of the flight (written to a defaults file, so they hold from boot).
PARAMS = {
    "SIM_SERVO_SPEED": 0, "SCHED_LOOP_RATE": 400, "LOG_BITMASK": 1114111, "LOG_DISARMED": 0,
    "AHRS_EKF_TYPE": 10, "EK2_ENABLE": 0, "EK3_ENABLE": 0, "ARMING_CHECK": 0, "THR_FAILSAFE": 0,
    "FS_GCS_ENABL": 0, "FS_LONG_ACTN": 0, "FS_SHORT_ACTN": 3, "RC_OVERRIDE_TIME": -1, "STALL_PREVENTION": 0,
    "AIRSPEED_CRUISE": 22, "TRIM_THROTTLE": 50,
}
AIRSPEED_MIN, AIRSPEED_MAX = 10.0, 30.0  # plane.parm: FBWB's throttle stick spans these


def plane_parm() -> Path:
    from perchlink.sitl.arduplane import find_arduplane

    return find_arduplane().parent / "plane.parm"


class Servos:
    """SERVO_OUTPUT_RAW samples (vehicle time, servo2, servo3) collected by the reader thread."""

    def __init__(self, ap: ArduPlane):
        self.rows: list[tuple[float, int, int]] = []
        ap.add_listener(self._take)

    def _take(self, m) -> None:
        if m.get_type() == "SERVO_OUTPUT_RAW":
            self.rows.append((m.time_usec * 1e-6, m.servo2_raw, m.servo3_raw))

    def mean(self, t0: float, t1: float) -> tuple[float, float, int]:
        sel = [(s2, s3) for t, s2, s3 in self.rows if t0 <= t <= t1]
        if not sel:
            return math.nan, math.nan, 0
        return sum(s for s, _ in sel) / len(sel), sum(s for _, s in sel) / len(sel), len(sel)


def fly(workdir: str | Path, *, speedup: float = 4.0, airspeed: float = 22.0, doublets: int = 3,
        amplitude_us: float = 100.0, half_period_s: float = 0.3, cruise_s: float = 30.0, hold_s: float = 15.0,
        free_s: float = 5.0, phugoid_s: float = 25.0, altitude_m: float = 80.0, instance: int | None = None,
        log=print) -> dict:
    """Fly the schedule of the module docstring; returns the log path and the schedule (vehicle time, s).

    After the FBWB cruise: MANUAL at the cruise servo outputs for ``hold_s`` (an open-loop trim segment),
    ``doublets`` elevator doublets (``amplitude_us`` at servo 2, ``half_period_s``) each with ``free_s``
    of free response, then a 2 s elevator pulse and ``phugoid_s`` of free response (the phugoid);
    back to FBWB whenever the wings leave +-10 deg, and at the end. ``instance``: the SITL instance
    (-I; default: the first with free ports)."""
    from perchlink.sitl.arduplane import free_instance

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    extra = workdir / "fly_plane.parm"
    extra.write_text("".join(f"{k} {v}\n" for k, v in PARAMS.items()))
    out: dict = {"params": dict(PARAMS), "speedup": speedup, "airspeed_target_m_s": airspeed, "doublets": []}
    t_wall = time.monotonic()
    inst = free_instance(0) if instance is None else instance
    with ArduPlane(workdir, model="plane", speedup=speedup, instance=inst, defaults=[plane_parm(), extra]) as ap:
        servos = Servos(ap)
        ap.wait_ready(timeout=90.0, streams_hz=50)  # 50 Hz messages: the vehicle clock to 20 ms
        # MANUAL's RC2 -> servo2 gain (sign and the 0.8 of the default SERVO2_MIN/MAX), measured on the ground.
        ap.set_mode("MANUAL")
        ap.rc_override({1: 1500, 2: 1700, 3: 1000, 4: 1500})
        ap.run_for(1.0)
        m = ap.wait_message("SERVO_OUTPUT_RAW", 20.0, lambda m: m.servo2_raw != 1500)
        gain = (m.servo2_raw - 1500) / 200.0
        out["manual_rc2_to_servo2_gain"] = gain
        log(f"MANUAL: servo2 = 1500 + {gain:+.3f} (RC2 - 1500)")
        up = 1 if gain > 0 else -1  # RC2 direction that raises servo2 (nose up: Cm_delta_e > 0 upstream)
        # FBWA take-off, as ArduPilot's autotest (ground roll, then up elevator and full throttle).
        ap.set_mode("FBWA")
        ap.rc_override({1: 1500, 2: 1500, 3: 1000, 4: 1500})
        ap.arm()
        ap.rc_override({1: 1500, 2: 1500, 3: 2000, 4: 1500})
        ap.wait_for(lambda: (v := ap.latest("VFR_HUD")) is not None and v.groundspeed > 12.0, 120.0, "take-off roll")
        ap.rc_override({1: 1500, 2: 1500 + up * 250, 3: 2000, 4: 1500})
        ap.wait_for(lambda: (v := ap.latest("VFR_HUD")) is not None and v.alt > altitude_m, 180.0, "climb")
        # FBWB: wings level, altitude held, throttle stick = airspeed target.
        rc3 = int(round(1000 + 1000 * (airspeed - AIRSPEED_MIN) / (AIRSPEED_MAX - AIRSPEED_MIN)))
        hold = {1: 1500, 2: 1500, 3: rc3, 4: 1500}
        ap.set_mode("FBWB")
        ap.rc_override(hold)
        t0 = ap.sim_time
        ap.run_for(cruise_s)
        t1 = ap.sim_time
        cw = (t1 - min(15.0, 0.5 * cruise_s), t1)
        s2, s3, n = servos.mean(*cw)
        out["cruise"] = {"t0_s": cw[0], "t1_s": cw[1], "fbwb_start_s": t0, "servo2_us": s2, "servo3_us": s3,
                         "samples": n}
        log(f"FBWB cruise {cw[0]:.1f}-{cw[1]:.1f} s: servo2 {s2:.1f} us, servo3 {s3:.1f} us ({n} samples)")
        rc2_trim = int(round(1500 + (s2 - 1500) / gain))
        rc3_trim = int(round(s3))
        manual = {1: 1500, 2: rc2_trim, 3: rc3_trim, 4: 1500}
        du = int(round(amplitude_us / abs(gain)))

        def wings_level() -> bool:
            a = ap.latest("ATTITUDE")
            return a is None or abs(math.degrees(a.roll)) < 10.0

        def manual_hold(seconds: float) -> None:
            t_end = ap.sim_time + seconds
            while ap.sim_time < t_end:
                if not wings_level():
                    out.setdefault("releveled_s", []).append(ap.sim_time)
                    ap.set_mode("FBWB")
                    ap.rc_override(hold)
                    ap.run_for(8.0)
                    ap.set_mode("MANUAL")
                    ap.rc_override(manual)
                    t_end = ap.sim_time + seconds
                ap.run_for(min(0.5, max(t_end - ap.sim_time, 0.0)))

        ap.set_mode("MANUAL")
        ap.rc_override(manual)
        tm = ap.sim_time
        manual_hold(hold_s)
        out["manual_trim"] = {"t0_s": tm + 5.0, "t1_s": ap.sim_time, "rc2": rc2_trim, "rc3": rc3_trim}
        log(f"MANUAL trim hold {tm:.1f}-{ap.sim_time:.1f} s (RC2 {rc2_trim}, RC3 {rc3_trim})")
        for k in range(doublets):
            ta = ap.sim_time
            ap.rc_override({**manual, 2: rc2_trim + up * du})
            ap.run_for(half_period_s)
            tb = ap.sim_time
            ap.rc_override({**manual, 2: rc2_trim - up * du})
            ap.run_for(half_period_s)
            tc = ap.sim_time
            ap.rc_override(manual)
            manual_hold(free_s)
            td = ap.sim_time
            out["doublets"].append({"start_s": ta, "reverse_s": tb, "end_s": tc, "free_end_s": td,
                                    "rc2_trim": rc2_trim, "rc3_trim": rc3_trim, "rc2_step_us": up * du})
            log(f"doublet {k + 1}: {ta:.2f} / {tb:.2f} / {tc:.2f} s, free to {td:.2f} s")
        tp0 = ap.sim_time
        ap.rc_override({**manual, 2: rc2_trim - up * du // 2})  # nose-down pulse: the phugoid
        ap.run_for(2.0)
        tp1 = ap.sim_time
        ap.rc_override(manual)
        manual_hold(phugoid_s)
        out["phugoid_pulse"] = {"start_s": tp0, "end_s": tp1, "free_end_s": ap.sim_time}
        log(f"phugoid pulse {tp0:.1f}-{tp1:.1f} s, free to {ap.sim_time:.1f} s")
        ap.set_mode("FBWB")
        ap.rc_override(hold)
        ap.run_for(3.0)
        ap.disarm()  # closes the DataFlash log (LOG_DISARMED 0); let the logger write its last blocks
        t_end = time.monotonic() + 3.0
        while time.monotonic() < t_end and ap.sim_time < out["phugoid_pulse"]["free_end_s"] + 5.0:
            time.sleep(0.1)
        out["statustext"] = ap.statustexts[-10:]
    out["log"] = str(ap.newest_log()) if ap.newest_log() else None
    out["wall_s"] = time.monotonic() - t_wall
    return out


# ---------------------------------------------------------------------- reading the flight back

def read_truth(bin_path: str | Path) -> dict:
    """ArduPilot's simulator truth and inputs from its DataFlash log, as numpy arrays (s, SI, rad):
    SIM (attitude quaternion, altitude AMSL) joined with SIM2 (NED velocity, EAS) by time, IMU[0] GyrY
    (the pitch rate as the IMU saw it), RCOU C2/C3 (the physics' elevator and throttle inputs), MODE.

    alpha = atan2(w, u) of the body velocity R^T v_NED (no wind in these flights), V = |v| (TAS)."""
    import numpy as np
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(bin_path))
    sim, sim2, imu, rcou, modes = [], [], [], [], []
    while True:
        m = r.recv_match(type=["SIM", "SIM2", "IMU", "RCOU", "MODE"])
        if m is None:
            break
        t = m.get_type()
        if t == "SIM":
            sim.append((m.TimeUS, m.Q1, m.Q2, m.Q3, m.Q4, m.Alt, m.Roll, m.Pitch))
        elif t == "SIM2":
            sim2.append((m.TimeUS, m.VN, m.VE, m.VD, m.As))
        elif t == "IMU" and m.I == 0:
            imu.append((m.TimeUS, m.GyrY))
        elif t == "RCOU":
            rcou.append((m.TimeUS, m.C2, m.C3))
        elif t == "MODE":
            modes.append((m.TimeUS * 1e-6, int(m.Mode)))
    sim, sim2, imu, rcou = (np.array(a, float) for a in (sim, sim2, imu, rcou))
    t = sim[:, 0] * 1e-6
    vel = np.stack([np.interp(t, sim2[:, 0] * 1e-6, sim2[:, k]) for k in (1, 2, 3, 4)], axis=1)
    qw, qx, qy, qz = sim[:, 1], sim[:, 2], sim[:, 3], sim[:, 4]
    # R (body -> NED): first and third columns (body x and z axes in NED)
    r00, r10, r20 = 1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qw * qz), 2 * (qx * qz - qw * qy)
    r02, r12, r22 = 2 * (qx * qz + qw * qy), 2 * (qy * qz - qw * qx), 1 - 2 * (qx * qx + qy * qy)
    vn, ve, vd = vel[:, 0], vel[:, 1], vel[:, 2]
    u = r00 * vn + r10 * ve + r20 * vd
    w = r02 * vn + r12 * ve + r22 * vd
    theta = np.arcsin(np.clip(-r20, -1, 1))
    return {"t": t, "alpha": np.arctan2(w, u), "V": np.sqrt(vn * vn + ve * ve + vd * vd), "eas": vel[:, 3],
            "theta": theta, "roll": np.radians(sim[:, 6]), "alt": sim[:, 5], "vd": vd,
            "gamma": np.arcsin(np.clip(-vd / np.maximum(np.sqrt(vn * vn + ve * ve + vd * vd), 1e-6), -1, 1)),
            "t_imu": imu[:, 0] * 1e-6, "q": imu[:, 1], "t_rc": rcou[:, 0] * 1e-6,
            "elev_unit": (rcou[:, 1] - 1500.0) / 500.0, "throttle": (rcou[:, 2] - 1000.0) / 1000.0,
            "modes": modes}


def retime_from_log(res: dict, tr: dict) -> dict:
    """The schedule of :func:`fly` re-timed from the log itself: the script knows the vehicle's time only
    from the MAVLink stream, which lags it on a loaded machine (by seconds of simulated time at
    ``--speedup`` 4), so the windows are taken from the log: MANUAL from its MODE message, each doublet
    and the pulse from RCOU's elevator while in MANUAL (the first and last sample off trim, the first of
    the other sign). Returns a copy of ``res`` (the script's own times kept under ``scheduled``)."""
    import copy

    import numpy as np

    out = copy.deepcopy(res)
    out["scheduled"] = {k: copy.deepcopy(res[k]) for k in ("manual_trim", "doublets", "phugoid_pulse")}
    t_rc, u = tr["t_rc"], tr["elev_unit"]
    sched_manual = res["manual_trim"]["t0_s"] - 5.0
    modes = tr["modes"] + [(np.inf, -1)]
    manual = [(t, modes[i + 1][0]) for i, (t, m) in enumerate(modes[:-1]) if m == 0]  # MANUAL is mode 0
    if not manual:
        return out
    in_manual = np.zeros(len(t_rc), bool)
    for a, b in manual:
        in_manual |= (t_rc >= a) & (t_rc < b)
    t_man = min((a for a, _ in manual), key=lambda a: abs(a - sched_manual))
    first_start = res["doublets"][0]["start_s"] if res["doublets"] else res["phugoid_pulse"]["start_s"]
    ref_mask = in_manual & (t_rc >= t_man + 1.0) & (t_rc < first_start - 1.0)
    if not ref_mask.any():
        return out
    ref = float(np.median(u[ref_mask]))
    dev = np.where(in_manual, u - ref, 0.0)
    active = np.nonzero(np.abs(dev) > 1e-6)[0]
    episodes, cur = [], []
    for i in active:  # runs of off-trim samples, split where RCOU sat on trim for more than 0.25 s
        if cur and t_rc[i] - t_rc[cur[-1]] > 0.25:
            episodes.append(cur)
            cur = []
        cur.append(i)
    if cur:
        episodes.append(cur)
    shift = 0.0
    doublets = [e for e in episodes if (dev[e] > 0).any() and (dev[e] < 0).any()]
    pulses = [e for e in episodes if not ((dev[e] > 0).any() and (dev[e] < 0).any()) and t_rc[e[-1]] - t_rc[e[0]] > 1.0]
    used = set()
    for d in out["doublets"]:
        cands = [k for k, e in enumerate(doublets) if k not in used and abs(t_rc[e[0]] - d["start_s"]) < 4.0]
        if not cands:
            continue
        k = min(cands, key=lambda k: abs(t_rc[doublets[k][0]] - d["start_s"]))
        used.add(k)
        e = doublets[k]
        s0 = np.sign(dev[e[0]])
        rev = next(i for i in e if np.sign(dev[i]) == -s0)
        shift = float(t_rc[e[0]] - d["start_s"])
        d.update(start_s=float(t_rc[e[0]]), reverse_s=float(t_rc[rev]), end_s=float(t_rc[e[-1]]),
                 free_end_s=d["free_end_s"] + shift)
    p = out["phugoid_pulse"]
    cands = [e for e in pulses if abs(t_rc[e[0]] - p["start_s"]) < 4.0]
    if cands:
        e = min(cands, key=lambda e: abs(t_rc[e[0]] - p["start_s"]))
        shift = float(t_rc[e[0]] - p["start_s"])
        p.update(start_s=float(t_rc[e[0]]), end_s=float(t_rc[e[-1]]), free_end_s=p["free_end_s"] + shift)
    end_manual = next((b for a, b in manual if a <= p["start_s"] < b), p["free_end_s"])
    p["free_end_s"] = float(min(p["free_end_s"], end_manual))
    m = out["manual_trim"]
    m["t0_s"] = float(t_man + 5.0)
    if out["doublets"]:
        m["t1_s"] = float(out["doublets"][0]["start_s"] - 0.1)
    return out


def window_means(tr: dict, t0: float, t1: float) -> dict:
    """Means (and standard deviations) of the truth over a window: the measured trim."""
    import numpy as np

    m = (tr["t"] >= t0) & (tr["t"] <= t1)
    mr = (tr["t_rc"] >= t0) & (tr["t_rc"] <= t1)
    out = {k: float(np.mean(tr[k][m])) for k in ("alpha", "V", "eas", "theta", "gamma", "alt", "roll")}
    out |= {k + "_std": float(np.std(tr[k][m])) for k in ("alpha", "V", "theta", "alt")}
    out["elev_unit"] = float(np.mean(tr["elev_unit"][mr]))
    out["throttle"] = float(np.mean(tr["throttle"][mr]))
    out["samples"] = int(m.sum())
    return out


def model_trim_at(model, V: float, gamma: float = 0.0):
    """perchlink's trim at true airspeed ``V`` and flight-path angle ``gamma`` (the alpha whose trim
    speed is V, by root finding on trim())."""
    from scipy.optimize import brentq

    from perchlink.dynamics.trim import trim

    def f(a):
        tp = trim(model, a, {}, gamma)
        return (tp.V if math.isfinite(tp.V) else 1e3) - V

    a = brentq(f, math.radians(-4.5), math.radians(2.0), xtol=1e-10)  # CL > 0 and the elevator within limits
    return trim(model, a, {}, gamma)


def fit_short_period(tr: dict, t0: float, t1: float, steps: tuple[float, float, float] | None = None) -> dict:
    """Short-period eigenvalues of a doublet response: a least-squares fit of the two-state model

        d/dt (alpha, q) = [[a11, 1], [a21, a22]] (alpha, q) + [0, b] (u - u0),  u the elevator input

    (with theta_dot = q) to ArduPilot's truth alpha and pitch angle together (SIM/SIM2: no sensor noise or
    filter), plus an offset and a slow trend each (the phugoid), from a steady start at ``t0`` to ``t1``.
    The input is the doublet read off RCOU (its levels); its three switch times, which RCOU's ~15 Hz
    rate only brackets, are fitted as well (started from ``steps`` or from RCOU). Independent of
    perchlink's model; returns wn, zeta, the eigenvalue and the fit's normalized rms."""
    import numpy as np
    from scipy.optimize import least_squares

    m = (tr["t"] >= t0) & (tr["t"] <= t1)
    mr = (tr["t_rc"] >= t0) & (tr["t_rc"] <= t1)
    ta, al, th = tr["t"][m] - t0, tr["alpha"][m], tr["theta"][m]
    tu, uu = tr["t_rc"][mr] - t0, tr["elev_unit"][mr]
    u0 = float(uu[0])
    moved = np.abs(uu - u0) > 1e-6
    if not moved.any():
        raise ValueError(f"no elevator input between {t0:g} and {t1:g} s")
    first = float(uu[np.argmax(moved)])  # the doublet's first half, then the other extreme
    second = float(uu.min() if first > u0 else uu.max())
    if steps is None:
        s1 = float(tu[np.argmax(moved)])
        s2 = float(tu[np.argmax(np.abs(uu - second) < 1e-6)])
        s3 = float(tu[len(uu) - 1 - np.argmax(moved[::-1])]) + 0.5 * float(np.median(np.diff(tu)))
        steps = (s1 - 0.02, s2 - 0.02, s3 - 0.02)  # RCOU logs a change up to one sample late
    else:
        steps = tuple(x - t0 for x in steps)
    levels = (first - u0, second - u0, 0.0)

    def sim(p):
        """(alpha, theta) from a steady start: on each constant-input piece the exact solution
        x = x_eq + V e^{lambda t} V^-1 (x0 - x_eq), theta = theta0 + int q (closed form)."""
        a11, a21, a22, b, s1, d1, d2 = p[:7]
        s2, s3 = s1 + d1, s1 + d1 + d2
        A = np.array([[a11, 1.0], [a21, a22]])
        lam, V = np.linalg.eig(A)
        Vi = np.linalg.inv(V)
        knots = sorted([(0.0, 0.0), (s1, levels[0]), (s2, levels[1]), (s3, levels[2])])
        out_a, out_t = np.zeros(len(ta)), np.zeros(len(ta))
        x0, th0 = np.zeros(2, complex), 0.0
        for k, (tk, du) in enumerate(knots):
            t_next = knots[k + 1][0] if k + 1 < len(knots) else np.inf
            xeq = -np.linalg.solve(A, np.array([0.0, b * du]))
            c = Vi @ (x0 - xeq)
            sel = (ta >= tk) & (ta < t_next)
            for ts, is_end in ((ta[sel] - tk, False), (np.array([max(t_next - tk, 0.0)]) if np.isfinite(t_next)
                                                       else np.zeros(0), True)):
                e = np.exp(lam[:, None] * ts[None, :])
                x = xeq[:, None] + (V @ (c[:, None] * e))
                iq = xeq[1] * ts + (V[1, :] @ (c[:, None] * (e - 1.0) / lam[:, None]))
                if is_end:
                    if ts.size:
                        x0, th0 = x[:, 0], th0 + float(iq[0].real)
                else:
                    out_a[sel], out_t[sel] = x[0].real, th0 + iq.real
        return out_a, out_t

    sa, st = max(np.std(al), 1e-4), max(np.std(th), 1e-4)

    def res(p):
        xa, xt = sim(p)
        ca, ct, ka, kt = p[7:]
        return np.concatenate([(xa + ca + ka * ta - al) / sa, (xt + ct + kt * ta - th) / st])

    s1, s2, s3 = steps
    p0 = [-20.0, -150.0, -4.0, 30.0, s1, s2 - s1, s3 - s2, al[0], th[0], 0.0, 0.0]
    inf = np.inf
    lb = [-inf, -inf, -inf, -inf, s1 - 0.15, 0.02, 0.02, -inf, -inf, -inf, -inf]
    ub = [inf, inf, inf, inf, s1 + 0.15, 2.0, 2.0, inf, inf, inf, inf]
    p0[5], p0[6] = min(max(p0[5], 0.03), 1.9), min(max(p0[6], 0.03), 1.9)
    sol = least_squares(res, p0, bounds=(lb, ub), x_scale="jac", max_nfev=3000)
    a11, a21, a22 = sol.x[:3]
    lam = np.linalg.eigvals(np.array([[a11, 1.0], [a21, a22]]))
    lam = lam[np.argmax(lam.imag)]
    wn = abs(lam)
    return {"eigenvalue": [float(lam.real), float(lam.imag)], "wn": float(wn), "zeta": float(-lam.real / wn),
            "rms": float(np.sqrt(np.mean(sol.fun ** 2))), "a11": float(a11), "a21": float(a21), "a22": float(a22),
            "b": float(sol.x[3]), "input_levels": levels,
            "switch_s": [float(t0 + x) for x in np.cumsum(sol.x[4:7])],
            "samples": int(m.sum())}


def fit_phugoid(tr: dict, t0: float, t1: float) -> dict:
    """Phugoid from a free response (input constant on [t0, t1]): a damped oscillation
    V(t) = V_e + A e^{sigma t} cos(omega t + phi) + k t fitted to the truth airspeed (TAS), and the same
    sigma and omega fitted to the pitch angle at once. Returns wn, zeta and the eigenvalue."""
    import numpy as np
    from scipy.optimize import least_squares

    m = (tr["t"] >= t0) & (tr["t"] <= t1)
    t, V, th = tr["t"][m] - t0, tr["V"][m], tr["theta"][m]
    sv, st = max(np.std(V), 1e-4), max(np.std(th), 1e-6)

    def res(p):
        sig, om, ve, av, pv, the, at, pt, kv, kt = p
        e = np.exp(sig * t)
        return np.concatenate([(ve + av * e * np.cos(om * t + pv) + kv * t - V) / sv,
                               (the + at * e * np.cos(om * t + pt) + kt * t - th) / st])

    best = None
    for om0 in (0.3, 0.45, 0.6):  # a few starts around Lanchester's sqrt(2) g / V
        p0 = [-0.3, om0, V[-1], V[0] - V[-1], 0.0, th[-1], th[0] - th[-1], 0.0, 0.0, 0.0]
        sol = least_squares(res, p0, x_scale="jac", max_nfev=4000)
        if best is None or sol.cost < best.cost:
            best = sol
    sig, om = best.x[0], abs(best.x[1])
    wn = math.hypot(sig, om)
    return {"eigenvalue": [float(sig), float(om)], "wn": float(wn), "zeta": float(-sig / wn),
            "rms": float(np.sqrt(np.mean(best.fun ** 2))), "samples": int(m.sum())}


def replay_through_model(model, tr: dict, t0: float, t1: float, rate_hz: float = 400.0) -> dict:
    """perchlink's nonlinear model flown with the log's inputs: trimmed at the measured speed and
    flight-path angle over [t0, t0 + 1], then RCOU's elevator and throttle (zero-order hold, as logged)
    to ``t1`` in FlightCore. Returns a truth-like dict (t, alpha, theta, V, t_rc, elev_unit) for the
    same fits, and the rms differences to ArduPilot's truth."""
    import numpy as np

    from perchlink.simulation.simulator import FlightCore

    w = window_means(tr, t0, t0 + 1.0)
    tp = model_trim_at(model, w["V"], w["gamma"])
    core = FlightCore(model, tp, altitude=w["alt"], rate_hz=rate_hz)
    k = math.radians(20.0)
    n = int(round((t1 - t0) * rate_hz))
    t = t0 + np.arange(n + 1) / rate_hz
    trc, eu, thr = tr["t_rc"], tr["elev_unit"], tr["throttle"]
    i0 = max(int(np.searchsorted(trc, t0, side="right")) - 1, 0)
    e_ref, th_ref = eu[i0], thr[i0]  # the inputs the trim corresponds to
    out = {"alpha": [], "theta": [], "V": []}
    for ti in t:
        j = max(int(np.searchsorted(trc, ti, side="right")) - 1, 0)
        core.set_command("delta_e", tp.delta_e - k * (eu[j] - e_ref))
        core.set_command("throttle", min(max(tp.throttle + thr[j] - th_ref, 0.0), 1.0))
        y = core.y
        out["alpha"].append(math.atan2(y[1], y[0]))
        out["theta"].append(y[3])
        out["V"].append(math.hypot(y[0], y[1]))
        core.step()
    sim = {"t": t, **{kk: np.array(v) for kk, v in out.items()}, "t_rc": trc, "elev_unit": eu, "throttle": thr}
    rms = {}
    for kk in ("alpha", "theta", "V"):
        ref = np.interp(t, tr["t"], tr[kk])
        rms[kk] = float(np.sqrt(np.mean((sim[kk] - ref) ** 2)))
    sim["rms"] = rms
    return sim


def fly_json(workdir: str | Path, *, speedup: float = 4.0, airspeed: float = 22.0, altitude_m: float = 80.0,
             cruise_s: float = 40.0, log=print) -> dict:
    """The other half of "two physics, one autopilot": the same ArduPlane, the same parameters and the same
    FBWB cruise, but the physics is perchlink's model of ArduPilot's plane (sim/aircraft/
    ardupilot_sitl_plane.toml) through the JSON backend (:mod:`perchlink.sitl.ardupilot`), air-started at
    perchlink's trim of ``airspeed`` (TAS) at ``altitude_m``. Returns FBWB's steady servo outputs and the
    backend's truth log (/sim/state): if the two physics agree, ArduPlane settles on the same outputs."""
    from perchlink.dynamics import load_model
    from perchlink.dynamics.environment import Environment
    from perchlink.sitl import ardupilot as apj
    from perchlink.sitl.arduplane import free_instance

    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    params = dict(PARAMS, **apj.SITL_PARAMS)
    params.pop("SIM_RATE_HZ", None)  # the loop rate of the built-in flight (SCHED_LOOP_RATE 400) sets the frames
    params.pop("LOG_FILE_DSRMROT", None)
    extra = workdir / "fly_plane_json.parm"
    extra.write_text("".join(f"{k} {v}\n" for k, v in params.items()))
    model = load_model(ROOT / "sim" / "aircraft" / "ardupilot_sitl_plane.toml", env=Environment(altitude_m=0.0))
    tp = model_trim_at(model, airspeed)
    inst = free_instance(1)
    truth = workdir / "truth.mcap"
    be = apj.JsonBackend(model, port=apj.DEFAULT_PORT + 10 * inst, start=(tp, altitude_m), log=truth)
    out: dict = {"trim_V_m_s": tp.V, "trim_throttle": tp.throttle, "truth": str(truth)}
    rc3 = int(round(1000 + 1000 * (airspeed - AIRSPEED_MIN) / (AIRSPEED_MAX - AIRSPEED_MIN)))
    with be.background(wall_timeout=300):
        with ArduPlane(workdir / "arduplane", speedup=speedup, instance=inst, defaults=[plane_parm(), extra]) as ap:
            servos = Servos(ap)
            ap.wait_ready(120, streams_hz=50)
            ap.air_start(int(round(1000 + 1000 * tp.throttle)), settle_s=5.0)
            ap.set_mode("FBWB")
            ap.rc_override({1: 1500, 2: 1500, 3: rc3, 4: 1500})
            ap.run_for(cruise_s)
            t1 = ap.sim_time
            s2, s3, n = servos.mean(t1 - 15.0, t1)
            out |= {"t0_s": t1 - 15.0, "t1_s": t1, "servo2_us": s2, "servo3_us": s3, "samples": n}
            log(f"JSON physics, FBWB {t1 - 15:.1f}-{t1:.1f} s: servo2 {s2:.1f} us, servo3 {s3:.1f} us")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="working directory for ArduPlane (its logs/ go there)")
    p.add_argument("--speedup", type=float, default=4.0)
    p.add_argument("--airspeed", type=float, default=22.0, help="FBWB airspeed target, m/s (default 22)")
    p.add_argument("--doublets", type=int, default=3)
    p.add_argument("--amplitude-us", type=float, default=100.0, help="doublet amplitude at servo2, us (default 100)")
    p.add_argument("--also-json-physics", action="store_true",
                   help="then fly the same FBWB cruise on perchlink's model through the JSON backend (fly_json)")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    say = (lambda *_: None) if a.json else print
    res = fly(a.out, speedup=a.speedup, airspeed=a.airspeed, doublets=a.doublets, amplitude_us=a.amplitude_us,
              log=say)
    if a.also_json_physics:
        res["json_physics"] = fly_json(Path(a.out) / "json_physics", speedup=a.speedup, airspeed=a.airspeed, log=say)
    print(json.dumps(res, indent=2) if a.json else f"log: {res['log']} ({res['wall_s']:.1f} s wall)")
    return 0 if res["log"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
