"""Which kind of flight log a file is, from its content (never from its extension alone).

:func:`detect_format` looks at the first bytes and records of a file:

* ``"mcap"``: the MCAP magic ``\\x89MCAP0\\r\\n``;
* ``"ulog"``: the PX4 ULog magic ``ULog\\x01\\x12\\x35`` (then a version byte and a timestamp);
* ``"dataflash_bin"``: ArduPilot DataFlash binary: records ``0xA3 0x95 <type>``, the first a FMT
  record (type 0x80) whose body defines a message with a printable name and format string;
* ``"dataflash_text"``: the text form (Mission Planner ``.log``, pymavlink ``DFReader_text``): lines
  of comma-separated values, the first record a ``FMT,`` line;
* ``"tlog"``: a ground-station telemetry log: 8-byte big-endian microseconds since the Unix epoch
  (2000..2100), then a MAVLink 1 (0xFE) or 2 (0xFD) frame, repeated; most of the start of the file
  must parse this way.

Anything else raises :class:`~perchlink.errors.InputError` with what the file starts with.
:func:`check_format` refuses a file that is not the format it would be read as.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

from ..errors import InputError

FORMATS = ("mcap", "tlog", "dataflash_bin", "dataflash_text", "ulog")
#: What each format is called in messages.
DESCRIPTION = {
    "mcap": "an MCAP recording",
    "tlog": "a MAVLink telemetry log (tlog)",
    "dataflash_bin": "an ArduPilot DataFlash binary log",
    "dataflash_text": "an ArduPilot DataFlash text log",
    "ulog": "a PX4 ULog",
}

MCAP_MAGIC = b"\x89MCAP0\r\n"
ULOG_MAGIC = b"ULog\x01\x12\x35"
DF_HEAD = b"\xa3\x95"
DF_FMT_TYPE = 0x80
_DF_FMT = struct.Struct("<BB4s16s64s")  # Type, Length, Name, Format, Columns (89 bytes with the header)
_PROBE = 64 * 1024


def _printable(b: bytes) -> bool:
    return all(32 <= c < 127 for c in b)


def _df_fmt_ok(data: bytes, p: int) -> bool:
    """A plausible DataFlash FMT record at ``p``."""
    if data[p:p + 3] != DF_HEAD + bytes([DF_FMT_TYPE]) or p + 3 + _DF_FMT.size > len(data):
        return False
    _typ, length, name, fmt, _cols = _DF_FMT.unpack_from(data, p + 3)
    name, fmt = name.split(b"\0", 1)[0], fmt.split(b"\0", 1)[0]
    return 3 <= length <= 255 and bool(name) and _printable(name) and _printable(fmt)


def _is_dataflash_text(data: bytes) -> bool:
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        if e.start < len(data) - 4:  # a multi-byte character cut by the probe is fine
            return False
        text = data[:e.start].decode("utf-8")
    lines = [ln.strip() for ln in text.lstrip("\ufeff").splitlines() if ln.strip()]
    if not lines or not lines[0].startswith("FMT,"):
        return False
    # FMT, Type, Length, Name, Format, Columns...
    parts = [x.strip() for x in lines[0].split(",")]
    return len(parts) >= 5 and parts[1].isdigit() and parts[2].isdigit()


def _is_tlog(data: bytes) -> bool:
    from .convert import TlogStats, iter_tlog

    st = TlogStats()
    n = 0
    end = 0
    for _ts, frame in iter_tlog(data, st):
        n += 1
        end += 8 + len(frame)
        if n >= 50:
            break
    if n == 0:
        return False
    if n == 1:
        return st.skipped_bytes == 0  # a tiny file with one record
    return st.skipped_bytes <= 0.2 * (end + st.skipped_bytes)


def sniff(data: bytes) -> str | None:
    """The format of a file that starts with ``data`` (its first bytes), or None."""
    if data.startswith(MCAP_MAGIC):
        return "mcap"
    if data.startswith(ULOG_MAGIC):
        return "ulog"
    if data.startswith(DF_HEAD):
        return "dataflash_bin" if _df_fmt_ok(data, 0) else None
    if data.lstrip(b"\xef\xbb\xbf \t\r\n").startswith(b"FMT,"):
        return "dataflash_text" if _is_dataflash_text(data) else None
    if len(data) > 9 and _is_tlog(data):  # also a tlog with a few damaged bytes first (resynchronised)
        return "tlog"
    return None


def _describe_start(data: bytes) -> str:
    head = data[:16]
    if head and _printable(head.replace(b"\n", b" ").replace(b"\r", b" ").replace(b"\t", b" ")):
        return f"text {head.decode()!r}"
    return "bytes " + head.hex(" ")


def detect_format(path: str | os.PathLike) -> str:
    """``"mcap"``, ``"tlog"``, ``"dataflash_bin"``, ``"dataflash_text"`` or ``"ulog"``, from the
    content of ``path``. Raises :class:`InputError` for a missing, empty or unrecognised file."""
    p = Path(path)
    if not p.exists():
        raise InputError("file not found", file=p)
    if not p.is_file():
        raise InputError("not a file", file=p)
    with open(p, "rb") as f:
        data = f.read(_PROBE)
    if not data:
        raise InputError("empty file (0 bytes): not a tlog, DataFlash, ULog or MCAP log", file=p)
    fmt = sniff(data)
    if fmt is None:
        raise InputError(
            f"not a log perchlink can import: not a tlog (8-byte big-endian time + MAVLink frame per "
            f"record), not DataFlash (binary 0xA3 0x95 0x80 FMT records, or text 'FMT,' lines), not a "
            f"ULog ('ULog' magic) nor MCAP; it starts with {_describe_start(data)}", file=p)
    return fmt


#: ``--format`` choices of ``perchlink log import`` and the formats each accepts.
FORMAT_CHOICES = {"auto": FORMATS, "tlog": ("tlog",), "dataflash": ("dataflash_bin", "dataflash_text"),
                  "ulog": ("ulog",)}


def check_format(path: str | os.PathLike, expected: str = "auto") -> str:
    """The detected format of ``path``; :class:`InputError` if it is not one of ``expected``
    (a key of :data:`FORMAT_CHOICES`, or a format name)."""
    want = FORMAT_CHOICES.get(expected, (expected,))
    got = detect_format(path)
    if got not in want:
        names = " or ".join(DESCRIPTION.get(w, w) for w in want)
        raise InputError(f"not {names}: its content is {DESCRIPTION[got]}"
                         + (" (pass --format auto to import it as what it is)" if expected != "auto" else ""),
                         file=path)
    return got
