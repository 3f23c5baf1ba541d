"""Small pieces every subcommand shares: argument types, aircraft option, JSON output."""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError


def _decimals(text: str) -> int:
    """Digits after the decimal point as typed ('-2.50' -> 2, '1e-3' -> 3)."""
    try:
        exp = Decimal(text.strip()).as_tuple().exponent
    except (InvalidOperation, ValueError):
        return 12
    return max(0, -exp) if isinstance(exp, int) else 12


def angle_list(text: str) -> list[float]:
    """Degrees from 'A', 'A,B,C' or 'START:STOP:STEP' (STOP included; negative values as typed,
    e.g. '-3:10:1', see :func:`allow_negative_values`). Range values are rounded to the decimals
    typed, so '0:1:0.1' gives 0.3, not 0.30000000000000004. Returned in degrees."""
    out: list[float] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if ":" in part:
                bits = [float(b) for b in part.split(":")]
                if len(bits) != 3 or bits[2] == 0:
                    raise ValueError
                start, stop, step = bits
                n = int(math.floor((stop - start) / step + 1e-9)) + 1
                if n < 1 or n > 100000:
                    raise ValueError
                nd = max(_decimals(b) for b in part.split(":"))
                out += [round(start + i * step, nd) for i in range(n)]
            else:
                out.append(float(part))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"'{part}' is not an angle list (use A, A,B or START:STOP:STEP)") from None
    if not out or not all(math.isfinite(v) for v in out):
        raise argparse.ArgumentTypeError(f"'{text}' gives no finite angles")
    return out


def number(*, positive: bool = False, what: str = "a number"):
    """An argparse type: a finite float (and > 0 with ``positive``), with a message naming ``what``."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{text}' is not {what}") from None
        if not math.isfinite(v) or (positive and v <= 0):
            raise argparse.ArgumentTypeError(f"'{text}' must be {'a positive' if positive else 'a finite'} "
                                             f"{what.removeprefix('a ').removeprefix('an ')}")
        return v

    return parse


class _OneAircraft(argparse.Action):
    """The aircraft given as a positional or as ``--aircraft`` (either, not two different ones)."""

    def __call__(self, parser, namespace, values, option_string=None):
        if values is None:  # the optional positional matched nothing: keep what --aircraft set
            return
        if getattr(namespace, self.dest, None) not in (None, values):
            parser.error("give the aircraft once (as the first argument or with --aircraft)")
        setattr(namespace, self.dest, values)


def add_aircraft_arg(p: argparse.ArgumentParser, positional: bool = False) -> None:
    help_ = "aircraft file (TOML) or the name of a shipped one (default: ares_c)"
    if positional:  # also accepts --aircraft, as the other subcommands do
        p.add_argument("aircraft", nargs="?", default=None, action=_OneAircraft, help=help_)
        p.add_argument("--aircraft", dest="aircraft", default=None, action=_OneAircraft, help=argparse.SUPPRESS)
    else:
        p.add_argument("--aircraft", default=None, help=help_)


def add_set_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="actuator setting, angles in degrees (iota, theta_b, theta_t, delta_a, delta_e, "
                        "throttle); repeat for several")


def add_json_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print machine-readable JSON instead of a table")


def add_foxglove_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-foxglove", action="store_true",
                   help="leave the Foxglove topics (3-D frames, aircraft, cg pose, events log) out of the MCAP log")


def foxglove_arg(args: argparse.Namespace) -> bool:
    """Whether this command's MCAP logs carry the Foxglove topics (also made the process default, for
    the recorders the command's API calls open)."""
    from ..recording.foxglove import set_default_enabled

    on = not getattr(args, "no_foxglove", False)
    set_default_enabled(on)
    return on


def _plain(o: Any) -> Any:
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if isinstance(o, np.ndarray):
        return _plain(o.tolist())
    if isinstance(o, (np.floating, float)):
        v = float(o)
        return v if math.isfinite(v) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


def typed_values(args: argparse.Namespace) -> list[float]:
    """The numbers the user typed for the angles and settings (``--alpha``, ``--gamma``, ``--set
    NAME=VALUE``), to be echoed as typed by :func:`print_json`."""
    out: list[float] = []
    for name in ("alpha", "gamma"):
        v = getattr(args, name, None)
        out += [float(x) for x in (v if isinstance(v, (list, tuple)) else [v]) if isinstance(x, (int, float))]
    for item in getattr(args, "set", None) or []:
        try:
            out.append(float(str(item).split("=", 1)[1]))
        except (IndexError, ValueError):
            pass
    return [v for v in out if math.isfinite(v)]


def _snap(o: Any, typed: list[float]) -> Any:
    """``o`` with every float that is a typed value up to rounding (1e-12 relative, e.g. the round
    trip through radians) replaced by the value as typed."""
    if isinstance(o, dict):
        return {k: _snap(v, typed) for k, v in o.items()}
    if isinstance(o, list):
        return [_snap(v, typed) for v in o]
    if isinstance(o, float) and not isinstance(o, bool):
        for v in typed:
            if o != v and abs(o - v) <= 1e-12 * max(1.0, abs(v)):
                return v
    return o


def print_json(obj: Any, typed: list[float] | None = None) -> None:
    """``obj`` as JSON on stdout; ``typed``: numbers the user typed (see :func:`typed_values`),
    which come back as typed (-3, not -3.0000000000000004 after degrees -> radians -> degrees)."""
    plain = _plain(obj)
    if typed:
        plain = _snap(plain, list(typed))
    json.dump(plain, sys.stdout, indent=2)
    sys.stdout.write("\n")


#: A negative number, or a list or range of numbers starting with one ('-3', '-3:10:1', '-2,0,2').
NEGATIVE_VALUES = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?([:,][-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?)*$")


def allow_negative_values(parser: argparse.ArgumentParser) -> None:
    """Let option values such as ``--alpha -3:10:1`` start with a minus sign (argparse takes only a
    plain negative number for a value, anything else beginning with '-' for an option)."""
    parser._negative_number_matcher = NEGATIVE_VALUES  # noqa: SLF001 - argparse has no public hook


def check_output(path: str | os.PathLike, what: str = "output file") -> Path:
    """``path`` if a file can be written there (its folder is made if missing), else an InputError
    naming the path and the reason, before any work is done."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"cannot write the {what}: it is a folder", file=str(p))
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        existed = p.exists()
        with open(p, "ab"):
            pass
        if not existed:
            p.unlink()
    except OSError as e:
        raise InputError(f"cannot write the {what} ({e.strerror or e})", file=str(p)) from None
    return p


def check_output_dir(path: str | os.PathLike, what: str = "output folder") -> Path:
    """``path`` as a folder files can be written in (made if missing), else an InputError."""
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / f".perchlink-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise InputError(f"cannot write in the {what} ({e.strerror or e})", file=str(p)) from None
    return p


def print_table(rows: list[dict], columns: list[tuple[str, str, str]]) -> None:
    """Rows as a fixed-width table; columns are (key, header, format)."""
    heads = [h for _, h, _ in columns]
    cells = [[(fmt.format(r[k]) if r.get(k) is not None else "-") for k, _, fmt in columns] for r in rows]
    widths = [max(len(h), *(len(c[i]) for c in cells)) if cells else len(h) for i, h in enumerate(heads)]
    print("  ".join(h.rjust(w) for h, w in zip(heads, widths)))
    for c in cells:
        print("  ".join(v.rjust(w) for v, w in zip(c, widths)))


def require_file(path: str, what: str = "file") -> str:
    import os

    if not os.path.isfile(path):
        raise InputError(f"{what} not found", file=path)
    return path
