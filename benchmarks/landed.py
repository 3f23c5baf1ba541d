"""The landed version of perchlink, unpacked from git, for benchmarks that compare against it in the same run.

``landed_tree(ref, tmp)`` writes ``perchlink/`` and ``sim/`` of commit ``ref`` under ``tmp`` and returns
the folder to put first on ``PYTHONPATH`` (it wins over the editable install). ``run_in(tree, code)``
runs Python code there and returns its stdout (a child process: two versions of one package cannot
share a process). Benchmarks alternate rounds of the child and of this tree, so both see the same load.
"""

from __future__ import annotations

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: The last commit before the issue-15 single-flight speed work (the numbers the targets were set on).
BASELINE = "dabc5fd"


def landed_tree(ref: str, tmp: str) -> str:
    base = os.path.join(tmp, f"landed_{ref}")
    if not os.path.isdir(base):
        os.makedirs(base)
        arch = subprocess.run(["git", "-C", ROOT, "archive", ref, "perchlink", "sim"], check=True,
                              capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", base], input=arch, check=True)
    return base


def env_for(tree: str | None) -> dict:
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    if tree:
        env["PYTHONPATH"] = tree
    return env


def run_in(tree: str, code: str, args: list[str] = ()) -> str:
    p = subprocess.run([sys.executable, "-c", code, *args], env=env_for(tree), cwd=tree, capture_output=True,
                       text=True)
    if p.returncode != 0:
        raise SystemExit(f"the landed version failed:\n{p.stderr}")
    return p.stdout
