"""MAVLink links: UDP endpoints (``udpout``/``udpin``), their peers, framing of received datagrams, counters.

A :class:`Link` is one socket with its own MAVLink channel (sequence numbers, signing link id) and its
own stream table; :func:`split_frames` cuts a datagram into whole frames before anything decodes them;
:class:`Counters` counts what happened on every link (SYS_STATUS and the summary line report them).
"""

from __future__ import annotations

import os
import socket
import struct
from dataclasses import dataclass, field

from ..errors import InputError
from .codec import Channel
from .streams import GCS_STREAMS, OFFBOARD_STREAMS
from .telemetry import COMPONENT_ID, SYSTEM_ID

#: Limits on the work one poll may do: datagrams read per link, frames queued.
MAX_DATAGRAMS_PER_POLL = 64
MAX_INBOX = 512
#: A peer of a udpin link that sent nothing valid for this long is dropped (the newest one is kept).
PEER_TIMEOUT_S = 10.0
MAX_PEERS = 8


# ------------------------------------------------------------------ link specs

def parse_link(spec: str) -> tuple[str, str, int]:
    """``udpout:HOST:PORT`` (send there, accept replies), ``udpin:HOST:PORT`` (bind there, reply to
    whoever sends; ``udp:`` is a synonym, as in MAVProxy) -> (mode, host, port)."""
    parts = str(spec).split(":")
    if len(parts) != 3 or parts[0] not in ("udpout", "udpin", "udp"):
        raise InputError(f"link '{spec}': expected udpout:HOST:PORT or udpin:HOST:PORT")
    mode = "udpin" if parts[0] == "udp" else parts[0]
    try:
        port = int(parts[2])
    except ValueError:
        raise InputError(f"link '{spec}': port '{parts[2]}' is not a number") from None
    if not (0 <= port <= 65535) or (mode == "udpout" and port == 0):
        raise InputError(f"link '{spec}': port {port} out of range")
    host = parts[1] or "127.0.0.1"
    return mode, host, port


# ------------------------------------------------------------------ framing

def split_frames(data: bytes) -> tuple[list[bytes], int, int]:
    """Whole MAVLink 1/2 frames in one datagram -> (frames, junk runs skipped, truncated frames).

    Bytes before a start marker are junk; a frame whose declared length runs past the datagram is
    truncated (and ends the scan: what follows is inside it).
    """
    frames: list[bytes] = []
    junk = trunc = 0
    i, n = 0, len(data)
    while i < n:
        b = data[i]
        if b == 0xFD:
            if n - i < 12:
                trunc += 1
                break
            size = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif b == 0xFE:
            if n - i < 8:
                trunc += 1
                break
            size = 8 + data[i + 1]
        else:
            junk += 1
            j2, j1 = data.find(b"\xfd", i), data.find(b"\xfe", i)
            cand = [j for j in (j1, j2) if j >= 0]
            i = min(cand) if cand else n
            continue
        if i + size > n:
            trunc += 1
            break
        frames.append(data[i:i + size])
        i += size
    return frames, junk, trunc


# ------------------------------------------------------------------ counters

#: Counter names, in the order of the summary line. SYS_STATUS carries them as documented in
#: docs/sitl.md (errors_comm, errors_count1..4, drop_rate_comm).
COUNTERS = ("rx_datagrams", "rx_bytes", "rx_packets", "tx_packets", "tx_errors", "junk", "truncated", "bad_crc",
            "malformed", "unknown_id", "unsigned", "bad_signature", "replay", "dropped_flood", "kernel_drops",
            "not_for_us", "commands", "commands_accepted", "commands_denied", "commands_unsupported",
            "param_sets", "param_denied", "ftp_naks", "lockstep_frames", "lockstep_stale", "rc_failsafes",
            "manual_control", "missed_deadlines", "lag_resyncs", "refused_observer")


@dataclass
class Counters:
    values: dict[str, int] = field(default_factory=lambda: dict.fromkeys(COUNTERS, 0))

    def inc(self, name: str, n: int = 1) -> None:
        self.values[name] += n

    def __getitem__(self, name: str) -> int:
        return self.values[name]

    def snapshot(self) -> dict[str, int]:
        return dict(self.values)

    @property
    def bad_packets(self) -> int:
        v = self.values
        return v["junk"] + v["truncated"] + v["bad_crc"] + v["malformed"] + v["unknown_id"]

    @property
    def signing_drops(self) -> int:
        v = self.values
        return v["unsigned"] + v["bad_signature"] + v["replay"]


# ------------------------------------------------------------------ links

class _Writer:
    """File-like object pymavlink's MAVLink.send() writes packed frames to: sends to the link's peers."""

    def __init__(self, link: Link):
        self.link = link

    def write(self, buf: bytes) -> None:
        self.link.send_raw(buf)


class Link:
    """One UDP endpoint with its own MAVLink channel (sequence numbers, signing link id) and streams.

    ``udpout``: binds an ephemeral port on the same host family and sends to HOST:PORT; replies are
    accepted from anyone. ``udpin``: binds HOST:PORT and sends to the peers that sent it a valid
    (and, with signing, correctly signed) packet recently.
    """

    def __init__(self, name: str, spec: str, kind: str, link_id: int, counters: Counters, *,
                 system_id: int = SYSTEM_ID):
        self.name, self.spec, self.kind, self.link_id = name, spec, kind, link_id
        self.mode, host, port = parse_link(spec)
        self.counters = counters
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 18)
        except OSError:
            pass
        self._ovfl = False
        so_rxq_ovfl = getattr(socket, "SO_RXQ_OVFL", 40 if os.name == "posix" else None)
        if so_rxq_ovfl is not None:
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, so_rxq_ovfl, 1)
                self._ovfl = True
                self._ovfl_opt = so_rxq_ovfl
            except OSError:
                pass
        self._kernel_drops = 0
        self.peers: dict[tuple[str, int], float] = {}
        self.reply_to: tuple[str, int] | None = None  # set while sending a reply to one peer only
        try:
            if self.mode == "udpin":
                self.sock.bind((host, port))
                self.target = None
            else:
                self.target = (socket.gethostbyname(host), port)
                self.sock.bind(("127.0.0.1" if self.target[0].startswith("127.") else "0.0.0.0", 0))
        except OSError as e:
            self.sock.close()
            raise InputError(f"link '{spec}': cannot bind: {e.strerror}") from None
        self.local = self.sock.getsockname()
        self.mav = Channel(_Writer(self), srcSystem=system_id, srcComponent=COMPONENT_ID)  # the SITL's framing
        self.mav.signing.link_id = link_id
        defaults = OFFBOARD_STREAMS if kind == "offboard" else GCS_STREAMS
        self.default_hz = dict(defaults)
        self.streams: dict[str, list[float]] = {n: [1.0 / hz if hz > 0 else -1.0, 0.0] for n, hz in defaults.items()}
        self.heartbeat_interval = 1.0
        self.next_heartbeat = 0.0  # wall clock (the server's), kept by the server

    # -- addresses
    def describe(self) -> str:
        if self.mode == "udpout":
            return f"{self.spec} (from {self.local[0]}:{self.local[1]})"
        return f"udpin:{self.local[0]}:{self.local[1]}"

    def targets(self) -> list[tuple[str, int]]:
        if self.target is not None:
            return [self.target]
        return list(self.peers)

    def saw_peer(self, addr: tuple[str, int], now: float) -> bool:
        """Note a valid packet from ``addr``; True if it is a new peer."""
        if self.target is not None:
            new = addr not in self.peers
            self.peers[addr] = now
            return new
        new = addr not in self.peers
        self.peers[addr] = now
        if new and len(self.peers) > MAX_PEERS:
            oldest = min(self.peers, key=self.peers.get)
            del self.peers[oldest]
        return new

    def expire_peers(self, now: float) -> list[tuple[str, int]]:
        """Peers silent for PEER_TIMEOUT_S (the most recent one of a udpin link is kept for sending)."""
        if not self.peers:
            return []
        newest = max(self.peers, key=self.peers.get)
        gone = [a for a, t in self.peers.items() if now - t > PEER_TIMEOUT_S]
        lost = []
        for a in gone:
            if self.target is None and a == newest:
                continue
            del self.peers[a]
            lost.append(a)
        return lost

    # -- I/O
    def send_raw(self, buf: bytes) -> None:
        for addr in ([self.reply_to] if self.reply_to is not None else self.targets()):
            try:
                self.sock.sendto(buf, addr)
                self.counters.inc("tx_packets")
            except (BlockingIOError, OSError):
                self.counters.inc("tx_errors")

    def recv_some(self, limit: int) -> list[tuple[bytes, tuple[str, int]]]:
        out = []
        sock = self.sock
        for _ in range(limit):
            try:
                if self._ovfl:
                    data, anc, _flags, addr = sock.recvmsg(65535, 64)
                    for level, typ, d in anc:
                        if level == socket.SOL_SOCKET and typ == self._ovfl_opt and len(d) >= 4:
                            total = struct.unpack("=I", d[:4])[0]
                            if total > self._kernel_drops:
                                self.counters.inc("kernel_drops", total - self._kernel_drops)
                                self._kernel_drops = total
                else:
                    data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # e.g. ICMP port unreachable reported on a udpout socket
                continue
            out.append((data, addr))
        return out

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass



__all__ = ["Link", "Counters", "COUNTERS", "parse_link", "split_frames", "MAX_DATAGRAMS_PER_POLL", "MAX_INBOX",
           "PEER_TIMEOUT_S", "MAX_PEERS"]
