"""The previous release, measured in the same run as this one: a checkout of its revision and a way to time it.

    from previous_release import run_in_previous
    out = run_in_previous("bench_estimate", "fit_times_second_order", repeat=3)

:data:`PREVIOUS_RELEASE` names the revision the benchmarks compare with (the state of ``main`` this release started
from; override with ``CALIBOPT_PREVIOUS_RELEASE=<rev>``). Its tree is checked out once with ``git worktree`` into
``benchmarks/.previous/<rev>`` (ignored by git) and the benchmark function runs there in a fresh interpreter whose
``calibopt`` is the old one (its compiled code cached apart: the cache keys on the source). Both sides run the same
benchmark function, from this file's directory, so a ratio is the code's and not the benchmark's. None (with the
reason printed) when there is no git checkout to take the revision from.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: main at the start of this release's work (2026-12-18): the lane-wise finite-loop Jacobians, the settled-loop
#: prior and the partial rows came after it
PREVIOUS_RELEASE = os.environ.get("CALIBOPT_PREVIOUS_RELEASE", "134a680")


def checkout(rev: str = PREVIOUS_RELEASE) -> Path | None:
    """The previous release's tree (made once), or None without git."""
    dest = REPO / "benchmarks" / ".previous" / rev
    if (dest / "calibopt" / "__init__.py").is_file():
        return dest
    try:
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "-f", str(dest), rev], check=True,
                       capture_output=True, text=True)
    except (OSError, subprocess.CalledProcessError) as exc:
        print(f"previous release {rev}: no checkout ({getattr(exc, 'stderr', exc)!s:.200})", file=sys.stderr)
        return None
    return dest


def run_in_previous(module: str, function: str, rev: str = PREVIOUS_RELEASE, **kwargs) -> dict | None:
    """``benchmarks/<module>.<function>(**kwargs)`` (a dict of numbers) run with the previous release's calibopt;
    None when it cannot run there (no checkout, or the function fails on the old code: the reason is printed)."""
    tree = checkout(rev)
    if tree is None:
        return None
    return _run_in_tree(tree, module, function, kwargs, f"previous release {rev}")


def run_fresh(module: str, function: str, **kwargs) -> dict | None:
    """The same with this tree's calibopt, in a fresh interpreter as the previous release is timed (a process that
    has run a benchmark's Monte Carlo first times its fits 1.1-1.8x slower than a fresh one, measured): the two are
    compared alike. None when it fails (the reason is printed)."""
    return _run_in_tree(REPO, module, function, kwargs, "this release")


def _run_in_tree(tree: Path, module: str, function: str, kwargs: dict, label: str) -> dict | None:
    code = (f"import json, sys; sys.path.insert(0, {str(REPO / 'benchmarks')!r}); import {module} as m; "
            f"print('@@' + json.dumps(m.{function}(**json.loads({json.dumps(json.dumps(kwargs))}))))")
    env = {**os.environ, "PYTHONPATH": str(tree)}
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=str(tree))
    line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("@@")), None)
    if proc.returncode or line is None:
        print(f"{label}: {module}.{function} failed ({(proc.stderr.strip().splitlines() or [''])[-1]})",
              file=sys.stderr)
        return None
    return json.loads(line[2:])
