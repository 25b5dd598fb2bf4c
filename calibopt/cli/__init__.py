"""Command line: ``calibopt run``, ``estimate``, ``identify``, ``design``, ``replan``, ``maneuver``, ``simulate``,
``noise-fit``, ``init``, ``cache``; one module per command, its parser beside its handler.

The CLI parses arguments, calls the library and writes files; a failure prints
one line ``calibopt: error: ...`` and exits with code 2 (bad input) or 3 (the
telemetry cannot determine some combinations), having written nothing.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

from calibopt._version import __version__
from calibopt.cli import cache, design, estimate, identify, init_, maneuver, noise_fit, replan, run, simulate
from calibopt.errors import CalibOptError
from calibopt.outputs import finite_json
from calibopt.outputs import release_locks as _release_locks

#: The commands, in the order ``calibopt --help`` lists them.
COMMANDS = (run, estimate, identify, design, replan, maneuver, simulate, noise_fit, init_, cache)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2
        self.exit(2, f"calibopt: error: {message} (see calibopt {self.prog.split()[-1]} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="calibopt", description="Design and run the in-flight calibration of a 3D orbital "
                                                  "gyrocompass (Earth horizon sensor + rate gyros).")
    parser.add_argument("--version", action="version", version=f"calibopt {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for mod in COMMANDS:
        mod.add_parser(sub)
    return parser


def _terminate(signum, frame):  # SIGTERM: unwind like Ctrl-C, so staging folders and pools are cleaned up
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _terminate)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            try:
                return args.func(args)
            finally:
                _release_locks()
    except CalibOptError as exc:
        print(f"calibopt: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:  # Ctrl-C: one line, the shell's code for SIGINT (staging folders already removed)
        print("calibopt: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `calibopt cache info | head -1`: the reader has gone, so has our output
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except OSError as exc:
        # writing the results failed after the checks passed (the disk filled up, the folder went away): one line;
        # the staging folder has been removed by its context manager, the previous output set is untouched
        if exc.filename is None:
            raise
        print(f"calibopt: error: {exc.filename}: {exc.strerror or exc} (check the path, its permissions and the "
              "free space)", file=sys.stderr)
        return 2



__all__ = ["build_parser", "finite_json", "main"]
