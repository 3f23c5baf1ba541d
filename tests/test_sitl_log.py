"""Every MAVLink message the SITL sends is in its log, byte for byte and with no sequence gap."""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from collections import Counter

os.environ.setdefault("MAVLINK20", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402
from test_out_of_table import STALL_PULL  # noqa: E402

from perchlink.recording import read_log  # noqa: E402
from perchlink.sitl import SitlServer  # noqa: E402


def test_log_holds_every_message_sent(model, tmp_path):
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    port = rx.getsockname()[1]
    got: list[bytes] = []
    done = threading.Event()

    def receive():
        while not done.is_set():
            try:
                got.append(rx.recv(65535))
            except socket.timeout:
                continue

    th = threading.Thread(target=receive, daemon=True)
    th.start()
    log = tmp_path / "sitl.mcap"
    try:
        # udpout: the vehicle sends to our socket from its first step, so nothing goes unheard
        srv = SitlServer(model, gcs=f"udpout:127.0.0.1:{port}", speedup=4.0, log=log)
        stats = srv.run(duration=3.0, wall_timeout=20.0)
        done.wait(0.5)  # let the last datagrams land, then stop the receiver
    finally:
        done.set()
        th.join(timeout=2.0)
        rx.close()
    assert stats.halted is None
    lg = read_log(log)
    logged = [frame for _, _, d, frame in lg.iter_raw() if d == "out"]
    assert len(got) > 300  # 3 s of telemetry at its default rates
    assert logged == got  # the same frames, byte for byte, in the order they were sent
    assert not any(lg.gaps.values()), lg.gaps  # sequence numbers prove nothing was lost on the way in
    # and every decoded message topic counts what went out of that type
    parser = mavlink.MAVLink(None)
    sent = Counter(parser.decode(bytearray(f)).get_type() for f in got)
    for name, n in sent.items():
        assert lg.topics[f"/mavlink/1/1/{name}"] == n, name


# ------------------------------------------------------------------ the aerodynamic table's excursions

STALL = STALL_PULL.format(duration=3.0, rate=250.0)


def _receiver():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    return rx


def _statustexts(rx) -> list[tuple[int, str]]:
    """(severity, text) of every STATUSTEXT waiting on ``rx`` (chunks joined by their id)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    out, parts = [], {}
    while True:
        try:
            data = rx.recv(65535)
        except (BlockingIOError, TimeoutError):
            break
        for m in parser.parse_buffer(data) or []:
            if m.get_type() != "STATUSTEXT":
                continue
            text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
            if m.id == 0:
                out.append((m.severity, text))
            else:
                parts.setdefault(m.id, [m.severity, ""])[1] += text
                if len(text) < 50:
                    out.append(tuple(parts.pop(m.id)))
    return out


def _axis_changes(events) -> list[tuple[str, bool]]:
    """(axis, leaving) of each aero event text, in order."""
    out = []
    for text in events:
        if text.startswith("leaves the aerodynamic table: "):
            out.append((text.split(": ", 1)[1].split(" ", 1)[0], True))
        elif " back inside the aerodynamic table" in text:
            out.append((text.split(" ", 1)[0], False))
    return out


def test_sitl_logs_the_aero_excursions_as_simulate_does(model, tmp_path):
    """A pull past stall with the tail beyond its table: the SITL's MCAP has the aero events simulate
    logs (the same check, EnvelopeWatch: the same axes leaving and coming back, within a step of the
    batch run's sample times at the same 250 Hz), and the ground station gets one STATUSTEXT per
    excursion naming the axis, its value, the table's edge and the model in use."""
    from perchlink.dynamics.envelope import run_envelope
    from perchlink.dynamics.model import ACTUATORS
    from perchlink.simulation.scenario import load_scenario
    from perchlink.simulation.simulator import simulate

    path = tmp_path / "stall_pull.toml"
    path.write_text(STALL)
    batch = simulate(model, load_scenario(path))
    summary, bev = run_envelope(model, batch.t, batch.column("alpha"), batch.act, ACTUATORS, V=batch.column("V"))
    assert {"alpha", "tail_incidence"} <= set(summary["out_of_table"])
    rx = _receiver()
    log = tmp_path / "stall.mcap"
    try:
        srv = SitlServer(model, scenario=str(path), gcs=f"udpout:127.0.0.1:{rx.getsockname()[1]}", speedup=8.0,
                         log=log)
        stats = srv.run(duration=3.0, wall_timeout=30.0)
        time.sleep(0.2)
        texts = _statustexts(rx)
    finally:
        rx.close()
    assert stats.halted is None
    sev = [e for e in read_log(log).events if e["kind"] == "aero"]
    assert _axis_changes(e["text"] for e in sev) and sorted(_axis_changes(e["text"] for e in sev)) == \
        sorted(_axis_changes(text for _, _, text in bev))
    for name in ("alpha", "tail_incidence"):
        t_sitl = min(e["t"] for e in sev if e["text"].startswith(f"leaves the aerodynamic table: {name} "))
        t_batch = min(t for t, _, text in bev if text.startswith(f"leaves the aerodynamic table: {name} "))
        assert abs(t_sitl - t_batch) <= 0.0081, name  # two 4 ms steps / samples
    o = summary["out_of_table"]
    for name, words in (("alpha", "post-stall model"), ("tail_incidence", "clamped to the table's edge")):
        lo, hi = o[name]["table_deg"]
        edge = hi if o[name]["beyond_deg"] > 0 else lo
        mine = [(s, t) for s, t in texts if t.startswith(f"{name} ")]
        assert mine and mine[0][0] == mavlink.MAV_SEVERITY_WARNING, texts
        assert f"deg beyond the table ({edge:g} deg): {words}" in mine[0][1], mine
        assert float(mine[0][1].split()[1]) == pytest.approx(edge, abs=2.0)  # just past the edge when it leaves
    back = [t for _, t in texts if "back inside the table (peak" in t]
    assert any(t.startswith("alpha ") for t in back) == any(not lv for ax, lv in _axis_changes(
        e["text"] for e in sev) if ax == "alpha")


class _Core:
    """A stand-in for FlightCore: time, loads (alpha, V) and actuator positions."""

    def __init__(self):
        from types import SimpleNamespace

        self.t, self.loads, self.act_list = 0.0, SimpleNamespace(alpha=0.0, V=20.0), [0.0] * 6


def test_aero_texts_are_rate_limited_and_the_log_is_simulates(model):
    """Alpha dithering about the table's edge 50 times in 10 s: the log events are run_envelope's on the
    same samples (the one code), the STATUSTEXTs one leaving (and its return) per AERO_TEXT_INTERVAL_S,
    the held-back excursions counted in the next."""
    from perchlink.dynamics.envelope import run_envelope
    from perchlink.dynamics.model import ACTUATORS
    from perchlink.sitl.events import AERO_TEXT_INTERVAL_S, PhysicsEvents

    edge = model.envelope(math.radians(90.0), {})["alpha"]["table_deg"][1]
    t = np.arange(0.0, 10.0, 0.004)
    alpha = np.radians(edge + 2.0 * np.sin(2 * np.pi * 5.0 * t + 0.1))
    logged, texts = [], []
    ev = PhysicsEvents(model, None, event=lambda kind, text, **f: logged.append((kind, text)),
                       statustext=lambda text, sev: texts.append(text), halt=None)
    core = _Core()
    for tk, ak in zip(t.tolist(), alpha.tolist()):
        core.t, core.loads.alpha = tk, ak
        ev.check(core)
    _, ref = run_envelope(model, t, alpha, np.zeros((len(t), len(ACTUATORS))), ACTUATORS)
    assert logged == [(k, text) for _, k, text in ref] and len(logged) == 41
    leaving = [x for x in texts if "beyond the table" in x]
    assert len(leaving) == math.ceil(10.0 / AERO_TEXT_INTERVAL_S)  # one per interval, not 50
    assert len([x for x in texts if "back inside" in x]) == len(leaving)
    assert "(+9 more not announced)" in leaving[1]  # 5 excursions a second, one of each 10 announced
    assert ev.watch.summary()["out_of_table"]["alpha"]["exits"] == 50


def test_ardupilot_backend_logs_and_announces_the_aero_excursion(model, tmp_path):
    """The JSON backend, under a fake ArduPilot holding full nose-up ruddervator: the same aero event in
    its MCAP where its logged alpha first passes the table's edge, and the STATUSTEXT on perchlink's own
    telemetry."""
    from test_ardupilot_json import MAP, Peer, trim_pwm

    from perchlink.dynamics.trim import trim
    from perchlink.sitl.ardupilot import JsonBackend

    tp = trim(model, math.radians(4.0), {})
    rx = _receiver()
    log = tmp_path / "ap.mcap"
    be = JsonBackend(model, port=0, servo_map=MAP, start=(tp, 100.0), start_free=True, log=log,
                     mavlink=f"udpout:127.0.0.1:{rx.getsockname()[1]}")
    try:
        with be.background(wall_timeout=60):
            peer = Peer(be.address[1])
            pwm = trim_pwm(be)
            for c in be.servo_map.channels:
                if c.actuator == "delta_e":
                    pwm[c.channel - 1] = c.pwm(be.model.aircraft.actuators["delta_e"].min)  # nose up
            for k in range(800):  # 2 s at 400 Hz
                peer.frame(400, k, pwm)
            peer.close()
        time.sleep(0.2)
        texts = _statustexts(rx)
    finally:
        rx.close()
    lg = read_log(log)
    aero = [e for e in lg.events if e["kind"] == "aero"]
    first = [e for e in aero if e["text"].startswith("leaves the aerodynamic table: alpha ")]
    edge = model.envelope(math.radians(90.0), {})["alpha"]["table_deg"][1]
    st = lg.arrays("/sim/state")
    beyond = st["t_payload"][np.degrees(st["alpha"]) > edge + 1e-7]
    assert first and len(beyond), (aero, np.degrees(st["alpha"].max()))
    # the event at the frame that crossed; the log keeps every 4th frame's state (100 Hz)
    assert beyond[0] - 0.0101 <= first[0]["t"] <= beyond[0] + 1e-9
    want = f"beyond the table ({edge:g} deg): post-stall model"
    assert any(t.startswith("alpha ") and want in t for _, t in texts), texts
