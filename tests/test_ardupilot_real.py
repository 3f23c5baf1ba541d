"""A real ArduPlane SITL flies perchlink's ARES-C through the JSON backend.

Needs ArduPlane: ``$ARDUPLANE_BIN`` or ``../shared/ardupilot/arduplane`` from the project root (skipped
with the reason otherwise). ArduPlane runs flat out (``--speedup`` 1000: it never sleeps), the physics in
this process; each flight is a few hundred simulated seconds and well under a minute of wall time.
Physics is checked on the truth the backend logged (/sim/state in its MCAP file), strictly; wall time
only loosely.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from shared_fixtures import ARDUPLANE, NEEDS_ARDUPLANE

from perchlink.sitl import ardupilot as apj
from perchlink.sitl.arduplane import ArduPlane, free_instance, straight_mission

ROOT = Path(__file__).resolve().parents[1]
MAP = ROOT / "sim" / "ardupilot" / "ares_c_servos.toml"
PARM = ROOT / "sim" / "ardupilot" / "ares_c.parm"
SPEEDUP = 1000.0

BINARY = ARDUPLANE
pytestmark = NEEDS_ARDUPLANE


def _defaults() -> list[Path]:
    plane = BINARY.with_name("plane.parm")
    return ([plane] if plane.is_file() else []) + [PARM]


class Flight:
    """Backend (this process, a thread) + ArduPlane; ``truth()`` reads the backend's log afterwards."""

    def __init__(self, model, workdir: Path):
        self.inst = free_instance(1)
        self.log = workdir / "truth.mcap"
        self.be = apj.JsonBackend(model, port=apj.DEFAULT_PORT + 10 * self.inst, servo_map=MAP, log=self.log)
        self.workdir = workdir
        self.marks: dict[str, float] = {}
        self.samples: dict[str, list] = {}

    def __enter__(self):
        self._bg = self.be.background(wall_timeout=240)
        self._bg.__enter__()
        try:
            self.ap = ArduPlane(self.workdir / "arduplane", speedup=SPEEDUP, instance=self.inst, defaults=_defaults())
            self.ap.wait_ready(120, streams_hz=2)
        except BaseException:
            self._bg.__exit__(None, None, None)
            raise
        return self

    def mark(self, name: str) -> None:
        self.marks[name] = self.be.core.t

    def __exit__(self, *exc):
        try:
            self.output = self.ap.output()
            self.ap.stop()
        finally:
            self._bg.__exit__(*exc)

    def truth(self) -> dict[str, np.ndarray]:
        from perchlink.recording.reader import read_log

        rows = [p for _, _, p in read_log(self.log).iter_messages("/sim/state")]
        return {k: np.array([r[k] for r in rows], float) for k in ("t", "altitude", "V", "delta_e", "throttle",
                                                                      "theta", "q", "alpha")}


def window(tr: dict, t0: float, t1: float) -> dict:
    m = (tr["t"] >= t0) & (tr["t"] <= t1)
    return {k: v[m] for k, v in tr.items()}


@pytest.fixture(scope="module")
def auto_flight(model, tmp_path_factory):
    """Air start in FBWA, then AUTO on a straight track north: 100 m level, then a climb leg to 140 m."""
    with Flight(model, tmp_path_factory.mktemp("auto")) as f:
        ap = f.ap
        # x of the waypoints, m north of home: level at 100 m to 4.5 km, climbing to 140 m at 6 km
        ap.upload_mission(straight_mission(ap.home, [(400, 100), (4500, 100), (6000, 140), (60000, 140)]))
        ap.air_start(1450, settle_s=5.0)
        ap.set_mode("AUTO")
        ap.rc_override(None)
        f.mark("auto")
        f.cruise = ap.param_get("AIRSPEED_CRUISE")
        ap.wait_for(lambda: f.be.core.y[4] >= 4500, 120, "the climb leg")
        f.mark("climb")
        ap.wait_for(lambda: f.be.core.y[4] >= 6000, 120, "the end of the climb leg")
        f.mark("arrive")
        ap.run_for(60.0, timeout=120)
        f.mark("end")
        f.texts = list(ap.statustexts)
    f.tr = f.truth()
    return f


def test_arduplane_reads_every_field(auto_flight):
    out = auto_flight.output
    assert "JSON received:" in out, out[-2000:]
    block = out.split("JSON received:", 1)[1].split("\n\n", 1)[0]
    got = [ln.strip() for ln in block.strip().splitlines()]
    assert got == ["timestamp", "imu: gyro", "imu: accel_body", "position", "attitude", "velocity", "airspeed"]
    assert "Failed to" not in out
    st = auto_flight.be.stats
    assert st.bad_packets == 0 and st.restarts == 0 and st.halted is None
    assert st.frame_rate == apj.SITL_PARAMS["SIM_RATE_HZ"]  # ares_c.parm's frame rate, reached after boot


def test_auto_holds_altitude_and_cruise_airspeed(auto_flight, model):
    f = auto_flight
    t0 = f.marks["auto"] + 30.0  # settled
    w = window(f.tr, t0, t0 + 120.0)
    assert w["t"][-1] - w["t"][0] > 119.0 and w["t"][-1] < f.marks["climb"]
    eas = w["V"] * np.sqrt(model.env.density(-100.0) / apj.RHO0)
    alt_err = np.abs(w["altitude"] - 100.0).max()
    spd_err = np.abs(eas - f.cruise).max()
    print(f"AUTO level 120 s: altitude within {alt_err:.3f} m of 100 m, EAS within {spd_err:.3f} m/s of "
          f"AIRSPEED_CRUISE {f.cruise:.2f}")
    assert alt_err < 1.0 and spd_err < 0.5


def test_steady_throttle_and_elevator_match_the_trim(auto_flight, model):
    """ArduPlane's steady outputs (it was given TRIM_THROTTLE but a neutral elevator trim) converge on
    perchlink's own trim of that speed."""
    from perchlink.sitl.server import initial_point

    tp, _, _ = initial_point(model)
    f = auto_flight
    w = window(f.tr, f.marks["auto"] + 90.0, f.marks["auto"] + 150.0)
    thr, de = float(w["throttle"].mean()), float(np.degrees(w["delta_e"].mean()))
    print(f"steady throttle {thr:.4f} vs trim {tp.throttle:.4f}; ruddervator {de:.3f} deg vs trim "
          f"{math.degrees(tp.delta_e):.3f} deg")
    assert abs(thr - tp.throttle) < 0.02
    assert abs(de - math.degrees(tp.delta_e)) < 0.3


def test_climb_leg_arrives_without_overshoot(auto_flight):
    f = auto_flight
    after = window(f.tr, f.marks["arrive"], f.marks["end"])
    during = window(f.tr, f.marks["climb"], f.marks["end"])
    final = window(f.tr, f.marks["arrive"] + 20.0, f.marks["end"])
    over = float(during["altitude"].max() - 140.0)
    arrive_err = float(abs(after["altitude"][0] - 140.0))
    print(f"climb 100 -> 140 m: {arrive_err:.2f} m from 140 m at the waypoint, overshoot {over:.2f} m, "
          f"then within {np.abs(final['altitude'] - 140).max():.2f} m")
    assert np.abs(final["altitude"] - 140.0).max() < 1.0
    assert over < 2.0
    assert arrive_err < 3.0  # ArduPlane slopes the altitude along the leg: it arrives close to the target


def test_fbwb_holds_altitude(model, tmp_path):
    with Flight(model, tmp_path) as f:
        ap = f.ap
        ap.air_start(1450, settle_s=5.0)
        # FBWB: the throttle stick sets the airspeed target between AIRSPEED_MIN and _MAX
        lo, hi, cruise = (ap.param_get(n) for n in ("AIRSPEED_MIN", "AIRSPEED_MAX", "AIRSPEED_CRUISE"))
        ap.rc_override({3: int(round(1000 + 1000 * (cruise - lo) / (hi - lo)))})
        ap.set_mode("FBWB")
        f.mark("fbwb")
        alt_target = -f.be.core.y[5]
        errs = []
        ap.add_listener(lambda m: errs.append(m.alt_error) if m.get_type() == "NAV_CONTROLLER_OUTPUT" else None)
        ap.run_for(80.0, timeout=120)
        f.mark("end")
        in_window = list(errs)  # the window only (stopping disarms and releases the sticks)
    tr = f.truth()
    w = window(tr, f.marks["fbwb"] + 20.0, f.marks["end"])
    band = float(np.abs(w["altitude"] - w["altitude"].mean()).max())
    tail = in_window[len(in_window) // 4:]
    print(f"FBWB 60 s: altitude within {band:.3f} m of its mean {w['altitude'].mean():.2f} m (entry "
          f"{alt_target:.2f} m), ArduPlane's altitude error max {max(abs(e) for e in tail):.3f} m")
    assert band < 0.5
    assert max(abs(e) for e in tail) < 0.5


@pytest.fixture(scope="module")
def maneuvers(model, tmp_path_factory):
    from perchlink.sitl.ardupilot_flights import perch_flight

    d = tmp_path_factory.mktemp("perch")
    return {k: perch_flight(model, d, kind=k, speedup=SPEEDUP) for k in ("perch", "pitch_up")}


def test_perch_under_arduplane_reaches_the_path_trim(maneuvers):
    """The perch under a real autopilot: morphed along the perch path by DO_SET_SERVO through ArduPlane (AUTO,
    altitude held, airspeed target = the path's trim), the aircraft slows to the perch trim, ArduPlane's
    integrator finds perchlink's end-trim ruddervator, nothing departs. (The paper's "the perch keeps the
    cruise ruddervator" is claim 11, which the shipped aircraft cannot meet: its perch end trim is +1.0 deg off
    the cruise one; ares_c_v1.toml met it here, -1.68 -> -1.54 deg. tests/test_paper_claims.py covers it.)"""
    p = maneuvers["perch"]
    print(p["summary"])
    assert p["halted"] is None and p["bad_packets"] == 0
    assert p["morph_end_deg"] == {"iota": pytest.approx(-5.0, abs=0.2), "theta_b": pytest.approx(-60.0, abs=0.2),
                                  "theta_t": pytest.approx(-68.0, abs=0.2)}
    # slowed by most of the way to the path's end trim, and arrived there
    assert p["V_before"] - p["V_after"] > 0.8 * (p["V_before"] - p["V_trim_end"]) > 1.0
    assert abs(p["V_after"] - p["V_trim_end"]) < 0.5
    assert abs(p["delta_e_after_deg"] - p["delta_e_trim_end_deg"]) < 0.3
    assert p["altitude_dev_max"] < 2.0 and p["alpha_max_deg"] < 8.0 and p["q_max_deg_s"] < 15.0
    assert p["dataflash"] and Path(p["dataflash"]).stat().st_size > 10000


def test_pitch_up_under_arduplane_slows_more(maneuvers):
    """The pitch-up without morphing (airspeed target only, along its own path): slowed to its own path trim,
    further than the perch (claim 10), with perchlink's end-trim ruddervator. (The contrast of claim 11, the
    pitch-up needing much more ruddervator than the perch, held on ares_c_v1.toml; on the shipped aircraft
    both move it about 1 deg: tests/test_paper_claims.py.)"""
    p, u = maneuvers["perch"], maneuvers["pitch_up"]
    print(u["summary"])
    assert u["halted"] is None and u["altitude_dev_max"] < 3.0
    assert u["V_before"] - u["V_after"] > 0.8 * (u["V_before"] - u["V_trim_end"]) > 1.0
    assert abs(u["V_after"] - u["V_trim_end"]) < 0.5 and u["V_after"] < p["V_after"] - 1.0
    assert abs(u["delta_e_after_deg"] - u["delta_e_trim_end_deg"]) < 0.3


def test_perch_dataflash_log_closes_the_loop(maneuvers, model, tmp_path, capsys):
    """ArduPlane's own DataFlash log of the perch flight (kept by the fixture: no second flight) goes
    through ``log import``, ``view`` and ``compare --aircraft``: consistent with the model it flew, the
    morph read from the log's RCOU through the aircraft's servo map where the ground station put it.
    (Most of the wall time is compare's short-period fits, not the log reading.)"""
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from perchlink.analysis.compare import compare_log
    from perchlink.cli import main
    from perchlink.sitl.ardupilot_flights import PERCH_END

    p = maneuvers["perch"]
    mcap, rrd = tmp_path / "perch.mcap", tmp_path / "perch.rrd"
    assert main(["log", "import", p["dataflash"], "-o", str(mcap)]) == 0
    assert main(["view", str(mcap), "--aircraft", "ares_c", "--no-predict", "--save", str(rrd)]) == 0
    capsys.readouterr()
    seen: dict[str, list[float]] = {}
    for ch in RrdReader(str(rrd)).stream():
        b = ch.to_record_batch()
        if "Scalars:scalars" in b.schema.names:
            seen.setdefault(ch.entity_path, []).extend(v[0] for v in b.column("Scalars:scalars").to_pylist())
    run = "/" + mcap.stem
    for a, end in PERCH_END.items():  # the morph, in degrees, read through the servo map
        assert seen[f"{run}/plot/actuators/{a}/actual"][-1] == pytest.approx(end, abs=0.2)
    assert len(seen[f"{run}/plot/servo/9"]) > 100 and f"{run}/plot/theta/measured" in seen

    c = compare_log(mcap, model)
    print("\n".join(f"{r['t0_s']:.1f}-{r['t1_s']:.1f} s {r['config_deg']} {r.get('verdict')}" for r in c.trims))
    assert c.verdict == "consistent", c.disagreements
    act = c.telemetry.actuators
    end = {a: math.degrees(float(act[a][-1])) for a in PERCH_END}
    assert end == {a: pytest.approx(v, abs=0.2) for a, v in PERCH_END.items()}
    cruise = [r for r in c.trims if r["t1_s"] < p["marks"]["start"]]
    morphed = [r for r in c.trims if r["t0_s"] > p["marks"]["ramp_end"]]
    assert cruise and morphed  # both configurations compared, each in its own logged configuration
    assert all(abs(cruise[0]["config_deg"][a]) < 0.1 for a in PERCH_END)  # before the first DO_SET_SERVO
    assert morphed[-1]["config_deg"]["theta_b"] == pytest.approx(-60.0, abs=0.2)
