"""The SITL's flight mode as ground stations read it: MAVProxy's own mode name (from the HEARTBEAT),
and MAVLink's standard-modes messages read by pymavlink's development dialect. Loopback only, bounded."""

from __future__ import annotations

import os
import socket
import time

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import all as dev  # noqa: E402
from shared_fixtures import MAVPROXY, MavProxy, free_udp_port  # noqa: E402

from perchlink.sitl import SitlServer  # noqa: E402


@pytest.fixture(scope="module")
def model():
    from perchlink.dynamics import load_model

    return load_model()


class DevClient:
    """A ground station speaking pymavlink's development dialect (it has AVAILABLE_MODES and CURRENT_MODE)."""

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(0.2)
        self.addr = ("127.0.0.1", port)
        self.mav = dev.MAVLink(None, srcSystem=255, srcComponent=190)

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.addr)

    def command(self, cmd: int, *p: float) -> None:
        p = list(p) + [0.0] * (7 - len(p))
        self.send(dev.MAVLink_command_long_message(1, 1, cmd, 0, *p))

    def collect(self, seconds: float) -> list:
        out, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            out += [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        return out

    def close(self) -> None:
        self.sock.close()


def of(msgs, name: str) -> list:
    return [m for m in msgs if m.get_type() == name]


def test_heartbeat_and_standard_modes_follow_who_commands(model):
    srv = SitlServer(model, scenario="perch", gcs="udpin:127.0.0.1:0", speedup=4.0)
    port = srv.addresses["gcs"][1]
    with srv.background():
        c = DevClient(port)
        try:
            c.send(dev.MAVLink_heartbeat_message(dev.MAV_TYPE_GCS, dev.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
            hb = of(c.collect(1.5), "HEARTBEAT")[-1]
            # the scenario drives the actuators: AUTO, and no other autopilot claimed
            assert (hb.autopilot, hb.custom_mode) == (dev.MAV_AUTOPILOT_GENERIC, 10)
            flags = dev.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | dev.MAV_MODE_FLAG_AUTO_ENABLED
            assert hb.base_mode & flags == flags
            assert mavutil.mode_string_v10(hb) == "AUTO"
            assert not of(c.collect(0.1), "CURRENT_MODE")  # not asked for: not sent
            c.command(dev.MAV_CMD_REQUEST_MESSAGE, dev.MAVLINK_MSG_ID_AVAILABLE_MODES, 0)
            got = c.collect(1.0)
            assert [a.result for a in of(got, "COMMAND_ACK")] == [dev.MAV_RESULT_ACCEPTED]
            modes = sorted(of(got, "AVAILABLE_MODES"), key=lambda m: m.mode_index)
            assert [(m.mode_index, m.number_modes, m.custom_mode, m.mode_name) for m in modes] == \
                [(1, 2, 0, "MANUAL"), (2, 2, 10, "AUTO")]
            assert all(m.standard_mode == dev.MAV_STANDARD_MODE_NON_STANDARD and
                       m.properties == dev.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE for m in modes)
            c.command(dev.MAV_CMD_REQUEST_MESSAGE, dev.MAVLINK_MSG_ID_AVAILABLE_MODES, 3)  # no third mode
            assert [a.result for a in of(c.collect(0.5), "COMMAND_ACK")] == [dev.MAV_RESULT_DENIED]
            c.command(dev.MAV_CMD_DO_SET_MODE, dev.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0)  # cannot be selected
            got = c.collect(0.5)
            assert [a.result for a in of(got, "COMMAND_ACK")] == [dev.MAV_RESULT_DENIED]
            assert "cannot be selected" in "".join(m.text for m in of(got, "STATUSTEXT"))
            # the ground station takes every actuator: MANUAL, said at once in CURRENT_MODE
            c.command(dev.MAV_CMD_DO_SET_ACTUATOR, 0, 0, 0, 0, 0, 0, 0)
            got = c.collect(2.5)
            cur = of(got, "CURRENT_MODE")
            assert cur and cur[0].custom_mode == 0 and cur[0].standard_mode == dev.MAV_STANDARD_MODE_NON_STANDARD
            assert len(cur) >= 2  # and again at 0.5 Hz
            hb = of(got, "HEARTBEAT")[-1]
            assert hb.custom_mode == 0 and not hb.base_mode & dev.MAV_MODE_FLAG_AUTO_ENABLED
            assert mavutil.mode_string_v10(hb) == "MANUAL"
        finally:
            c.close()
    assert [e[2] for e in srv.adapter.log if e[1] == "mode"] == ["mode MANUAL (0)"]


@pytest.mark.skipif(MAVPROXY is None, reason="mavproxy.py (PyPI mavproxy) is not installed")
def test_mavproxy_names_the_mode(model, tmp_path):
    port = free_udp_port()
    srv = SitlServer(model, scenario="perch", gcs=f"udpout:127.0.0.1:{port}", speedup=2.0)
    mp = None
    with srv.background():
        try:
            mp = MavProxy(port, tmp_path)
            mp.expect("Mode AUTO", timeout=30)  # was "Mode(0x000000c0)"
            mp.send("mode FBWA")
            mp.expect("Got COMMAND_ACK", "DO_SET_MODE", "DENIED")
            mp.send("long DO_SET_ACTUATOR 0 0 0 0 0 0 0")
            mp.expect("Got COMMAND_ACK", "DO_SET_ACTUATOR", "ACCEPTED")
            mp.expect("Mode MANUAL", timeout=10)
        finally:
            if mp is not None:
                mp.close()
    assert not any("Mode(" in line for line in mp.all)
