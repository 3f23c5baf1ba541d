"""Where the tests find the third-party fixtures and programs (never copied into the project): the shared flight
logs (``../shared/logs`` from the project root, or ``$PERCHLINK_SHARED_LOGS``) and a real ArduPlane
SITL build (``$ARDUPLANE_BIN``, default ``../shared/ardupilot/arduplane``). Tests that need one skip
with the reason when it is absent."""

from __future__ import annotations

import os
import queue
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from perchlink.sitl.arduplane import ArduPlaneNotFound, find_arduplane

ROOT = Path(__file__).resolve().parents[1]
LOGS = Path(os.environ.get("PERCHLINK_SHARED_LOGS") or ROOT.parent / "shared" / "logs")


def shared_log(name: str) -> Path:
    """The third-party log ``name``, or a skip saying where it was looked for."""
    p = LOGS / name
    if not p.is_file():
        pytest.skip(f"third-party log {name} not found in {LOGS} (set PERCHLINK_SHARED_LOGS to the folder "
                    "holding the shared logs)")
    return p


try:
    ARDUPLANE: Path | None = find_arduplane()
except ArduPlaneNotFound as e:
    ARDUPLANE, _WHY = None, str(e)
else:
    _WHY = ""

#: Module marks for tests that fly a real ArduPlane: slow, and skipped with the reason without one.
NEEDS_ARDUPLANE = [pytest.mark.slow, pytest.mark.skipif(ARDUPLANE is None, reason=f"no ArduPlane SITL: {_WHY}")]

#: mavproxy.py (PyPI mavproxy), a real ground station, or None.
MAVPROXY = shutil.which("mavproxy.py")


def free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class MavProxy:
    """mavproxy.py as a subprocess: commands on stdin, lines of stdout in a queue."""

    def __init__(self, port: int, basedir, ftp: bool = False):
        args = [MAVPROXY, f"--master=udpin:127.0.0.1:{port}", f"--state-basedir={basedir}"]
        if not ftp:
            args.append("--cmd=set param_ftp 0")
        self.proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, bufsize=1, cwd=str(basedir))
        self.lines: queue.Queue[str] = queue.Queue()
        self.all: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def expect(self, *needles: str, timeout: float = 10.0) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            self.all.append(line)
            if all(n in line for n in needles):
                return line
        raise AssertionError(f"MAVProxy never printed {needles!r}; last output:\n" + "\n".join(self.all[-30:]))

    def send(self, cmd: str) -> None:
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        try:
            if self.proc.poll() is None:
                self.send("exit")
                self.proc.wait(timeout=1.5)
        except (OSError, subprocess.TimeoutExpired, ValueError):
            pass
        for stop in (self.proc.terminate, self.proc.kill):
            if self.proc.poll() is None:
                stop()
                try:
                    self.proc.wait(timeout=3)
                except subprocess.TimeoutExpired:
                    pass
