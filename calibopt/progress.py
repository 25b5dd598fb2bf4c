"""Progress of long stages on stderr: tqdm bars on a terminal, log lines elsewhere.

Off a terminal (CI, ``nohup``, a notebook, a pipe) a stage prints one line when it starts and one
each time another 10 % is done, with the elapsed time and an estimate of the time left (linear
in the work done), so a long ``calibopt design`` is never silent.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable

_LINES = threading.Lock()


def _line(text: str) -> None:
    """One whole line in one write (the design's noise variants report from threads of their own: ``print`` writes
    the text and its newline apart, and two stages' lines ran together)."""
    with _LINES:
        sys.stderr.write(f"calibopt: {text}\n")
        sys.stderr.flush()


def stage(text: str) -> None:
    """One line naming a stage (off a terminal; a terminal has the bars)."""
    if not sys.stderr.isatty():
        _line(text)


def reporter(label: str, tty: bool | None = None) -> Callable[[int, int], None]:
    """A ``callback(done, total)`` for stage ``label``."""
    tty = sys.stderr.isatty() if tty is None else tty
    state: dict = {"bar": None, "t0": None, "next": 0.1}

    def update(done: int, total: int) -> None:
        if tty:
            from tqdm import tqdm

            if state["bar"] is None:
                state["bar"] = tqdm(total=total, desc=label, file=sys.stderr, leave=False)
            state["bar"].n = done
            state["bar"].refresh()
            if done >= total:
                state["bar"].close()
            return
        now = time.perf_counter()
        if state["t0"] is None:
            state["t0"] = now
            _line(f"{label}: started ({total} to do)")
        frac = done / total if total else 1.0
        if frac + 1e-12 >= state["next"] or done >= total:
            elapsed = now - state["t0"]
            left = elapsed * (1 - frac) / frac if frac > 0 else float("nan")
            _line(f"{label}: {done}/{total} ({100 * frac:.0f} %), {elapsed:.0f} s elapsed"
                  + (f", about {left:.0f} s left" if done < total else ", done"))
            while state["next"] <= frac + 1e-12:
                state["next"] += 0.1

    return update
