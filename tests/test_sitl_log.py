"""Every MAVLink message the SITL sends is in its log, byte for byte and with no sequence gap."""

from __future__ import annotations

import os
import socket
import threading
from collections import Counter

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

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
