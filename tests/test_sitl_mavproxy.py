"""A real MAVProxy (PyPI mavproxy) flies the SITL: connects, fetches, shows and sets parameters, and
gets ACCEPTED/DENIED for `servo set` and `long DO_SET_ACTUATOR`. Loopback only, bounded in time."""

from __future__ import annotations

import math
import time

import pytest
from shared_fixtures import MAVPROXY, MavProxy, free_udp_port

from perchlink.sitl import SitlServer

pytestmark = pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py (PyPI mavproxy) is not installed")


@pytest.fixture(scope="module")
def model():
    from perchlink.dynamics import load_model

    return load_model()


def test_mavproxy_params_and_servo_commands(model, tmp_path):
    port = free_udp_port()
    srv = SitlServer(model, gcs=f"udpout:127.0.0.1:{port}")
    core = srv.core
    n_params = len(srv.adapter.params)
    mp = None
    with srv.background():
        try:
            mp = MavProxy(port, tmp_path)
            mp.expect("online system 1", timeout=30)
            mp.expect(f"Received {n_params} parameters", timeout=15)
            mp.send("param show IOTA*")
            line = mp.expect("IOTA_MIN")
            assert float(line.split()[-1]) == pytest.approx(-15.0)
            mp.send("param set IOTA_MIN -10")
            end = time.monotonic() + 5
            while srv.adapter.params["IOTA_MIN"].value != -10.0 and time.monotonic() < end:
                time.sleep(0.05)
            assert srv.adapter.params["IOTA_MIN"].value == -10.0
            assert math.degrees(core.lo[0]) == pytest.approx(-10.0)
            mp.send("param show IOTA_MIN")
            assert float(mp.expect("IOTA_MIN").split()[-1]) == pytest.approx(-10.0)
            # servo 9 = iota, PWM over the (narrowed) limits [-10, 0] deg
            mp.send("servo set 9 1700")
            mp.expect("Got COMMAND_ACK", "DO_SET_SERVO", "ACCEPTED")
            assert math.degrees(core.cmd[0]) == pytest.approx(-3.0, abs=1e-6)
            mp.send("servo set 9 2500")
            mp.expect("Got COMMAND_ACK", "DO_SET_SERVO", "DENIED")
            assert math.degrees(core.cmd[0]) == pytest.approx(-3.0, abs=1e-6)
            mp.send("long DO_SET_ACTUATOR 0.25 nan nan nan nan nan 0")
            mp.expect("Got COMMAND_ACK", "DO_SET_ACTUATOR", "ACCEPTED")
            assert math.degrees(core.cmd[0]) == pytest.approx(-10 + 0.625 * 10, abs=1e-6)
            mp.send("long DO_SET_ACTUATOR nan 3 nan nan nan nan 0")
            mp.expect("Got COMMAND_ACK", "DO_SET_ACTUATOR", "DENIED")
            mp.send("param set IOTA_MIN -20")  # outside the aircraft's limits: refused
            mp.expect("IOTA_MIN", "outside")
            assert srv.adapter.params["IOTA_MIN"].value == -10.0
        finally:
            if mp is not None:
                mp.close()
    assert mp.proc.returncode is not None
    assert srv.stats.counters["commands_accepted"] >= 2 and srv.stats.counters["commands_denied"] >= 2


def test_mavproxy_falls_back_from_mavftp_at_once(model, tmp_path):
    """Without `set param_ftp 0`, MAVProxy asks for @PARAM/param.pck by MAVFTP; the NAK sends it to
    PARAM_REQUEST_LIST straight away."""
    port = free_udp_port()
    srv = SitlServer(model, gcs=f"udpout:127.0.0.1:{port}")
    n_params = len(srv.adapter.params)
    mp = None
    with srv.background():
        try:
            mp = MavProxy(port, tmp_path, ftp=True)
            mp.expect("online system 1", timeout=30)
            t0 = time.monotonic()
            mp.expect(f"Received {n_params} parameters", timeout=10)
            assert time.monotonic() - t0 < 4.0
        finally:
            if mp is not None:
                mp.close()
    assert srv.stats.counters["ftp_naks"] >= 1
