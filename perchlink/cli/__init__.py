"""The ``perchlink`` command: a thin shell over the Python API, one module per subcommand.

Each module in this package exposes ``register(subparsers)``; it adds its parser and sets
``func`` to a function that takes the parsed arguments and returns an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# Before numpy loads: the analysis works on small matrices (filters, fits), where BLAS threads cost
# more than they give (a compare ran 1.3x slower with them, and 4x slower with four running side by
# side on two cores). A user's own setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from ..errors import PerchlinkError  # noqa: E402 (after the thread settings)

#: Subcommand modules, in the order ``perchlink --help`` lists them. A module that is missing
#: (a feature not installed) is skipped rather than breaking every other subcommand.
SUBCOMMANDS = ("demo", "aero", "trim", "modes", "simulate", "report", "sitl", "log", "view", "compare", "identify",
               "replay", "montecarlo", "optimize")


def _wanted(argv: list[str] | None) -> tuple[str, ...]:
    """The subcommand modules to register for ``argv``: only the one named when the first argument is a
    subcommand (a command's start-up then imports only what that command's parser needs, not the
    defaults of every other command's: the analysis stack behind ``compare`` alone costs ~0.3 s);
    all of them otherwise (``--help``, ``--version``, a typo: argparse lists the choices)."""
    args = sys.argv[1:] if argv is None else argv
    if args and args[0] in SUBCOMMANDS:
        return (args[0],)
    return SUBCOMMANDS


def build_parser(argv: list[str] | None = None, *, only: tuple[str, ...] | None = None) -> argparse.ArgumentParser:
    """The ``perchlink`` parser; ``only``: register just these subcommands (default: those
    :func:`_wanted` picks for ``argv``; ``build_parser()`` with no arguments at all: every one)."""
    from .. import __version__

    p = argparse.ArgumentParser(
        prog="perchlink",
        description="Longitudinal flight dynamics, SITL and log replay for the morphing ARES-C perching aircraft.",
    )
    p.add_argument("--version", action="version", version=f"perchlink {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    if only is None:
        only = SUBCOMMANDS if argv is None else _wanted(argv)
    for name in only:
        try:
            mod = importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as e:
            if e.name and e.name.startswith(__name__):
                continue
            raise
        mod.register(sub)
    from ._common import allow_negative_values

    todo = [p]
    while todo:  # every parser and sub-parser: '--alpha -3:10:1' is a value, not an option
        q = todo.pop()
        allow_negative_values(q)
        for a in q._actions:  # noqa: SLF001 - argparse keeps its sub-parsers here
            if isinstance(a, argparse._SubParsersAction):  # noqa: SLF001
                todo += list(a.choices.values())
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except PerchlinkError as e:
        print(f"perchlink {args.command}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a file the command could not write (or read): the path and the reason, no traceback
        if e.filename is None or isinstance(e, (ConnectionError, TimeoutError)):
            raise
        what = f"{e.filename}: {e.strerror or e}"
        print(f"perchlink {args.command}: error: {what}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # output piped into `head` and the like: not an error of ours
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
