"""``calibopt cache``: the compiled-code cache: where it is, what it holds, clearing it."""

from __future__ import annotations

import argparse
import sys

import calibopt
from calibopt.errors import CalibOptError


def command(args: argparse.Namespace) -> int:
    cache = calibopt.compiled_cache()
    entries = cache.entries()
    if args.action == "clear":
        size = sum(e.size_bytes for e in entries) / 1024
        builds = sorted(d.name for d in cache.directory.glob(".build-*"))
        if not entries and not builds:
            print(f"calibopt: nothing to remove in {cache.directory}")
            return 0
        names = [e.path.name for e in entries] + builds
        print(f"calibopt: cache clear removes from {cache.directory}: " + ", ".join(names[:20])
              + (f", ... ({len(names) - 20} more)" if len(names) > 20 else ""))
        if not args.yes:
            if not sys.stdin.isatty():
                raise CalibOptError(f"cache clear would remove {len(entries)} file(s) ({size:.1f} KiB) from "
                                    f"{cache.directory}; add --yes to confirm")
            answer = input(f"remove {len(entries)} compiled file(s) ({size:.1f} KiB) from {cache.directory}, "
                           "shared by every calibopt on this machine? [y/N] ")
            if answer.strip().lower() not in ("y", "yes"):
                print("calibopt: nothing removed")
                return 0
        n = cache.clear()
        print(f"calibopt: removed {n} file(s) and build folder(s) calibopt wrote in {cache.directory} "
              f"({size:.1f} KiB); they are rebuilt when needed")
        return 0
    print(f"cache directory: {cache.directory}")
    print(f"compiler: {cache.compiler or 'none (CasADi virtual machine fallback)'}")
    print(f"files: {len(entries)}, {sum(e.size_bytes for e in entries) / 1024:.1f} KiB")
    bad = dict(cache.damaged())
    for e in entries:
        note = f"  (damaged: {bad[e.path]}; rebuilt on next use)" if e.path in bad else ""
        print(f"  {e.path.name}  {e.size_bytes / 1024:.1f} KiB{note}")
    return 0


def add_parser(sub) -> None:
    """Register the command and its options on the subcommand parser ``sub``."""
    cache = sub.add_parser("cache", help="inspect or clear the compiled-code cache")
    cache.add_argument("action", choices=["info", "clear"])
    cache.add_argument("--yes", action="store_true", help="clear without asking")
    cache.set_defaults(func=command)
