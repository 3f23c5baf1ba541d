"""Small pieces every subcommand shares: argument types, aircraft option, JSON output."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from ..errors import InputError


def angle_list(text: str) -> list[float]:
    """Degrees from 'A', 'A,B,C' or 'START:STOP:STEP' (STOP included). Returned in degrees."""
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
                out += [start + i * step for i in range(n)]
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


def print_json(obj: Any) -> None:
    json.dump(_plain(obj), sys.stdout, indent=2)
    sys.stdout.write("\n")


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
