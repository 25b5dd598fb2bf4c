"""``calibopt init``: a template study, an example study or the tutorial notebook to start from."""

from __future__ import annotations

import argparse
from pathlib import Path

import calibopt
from calibopt.errors import CalibOptError, OutputError
from calibopt.outputs import write_text as _write_text


def command(args: argparse.Namespace) -> int:
    if args.list:
        for name, desc in calibopt.list_examples().items():
            print(f"{name:16s} {desc}")
        print(f"{'(default)':16s} a commented template of every section (calibopt init FILE)")
        print("write one with: calibopt init --example NAME FILE.yaml; the tutorial notebook with: calibopt init "
              "--notebook FILE.ipynb")
        return 0
    if args.notebook:
        target = Path(args.notebook)
        if target.suffix.lower() != ".ipynb":
            raise OutputError(f"{target}: give a .ipynb file name")
        if target.exists():
            raise OutputError(f"{target} exists; calibopt init never overwrites a file (choose a new name)")
        _write_text(target, calibopt.tutorial_notebook_text())
        print(f"calibopt: wrote the tutorial notebook to {target}; open it with: jupyter lab {target}")
        return 0
    if args.file is None:
        raise CalibOptError("init needs a FILE to write (or --list to see the examples, --notebook FILE for the "
                            "tutorial)")
    target = Path(args.file)
    if target.suffix.lower() not in (".yaml", ".yml"):
        raise OutputError(f"{target}: give a .yaml file name")
    if target.exists():
        raise OutputError(f"{target} exists; calibopt init never overwrites a file (choose a new name)")
    text = calibopt.example_text(args.example) if args.example else calibopt.template_text(target.stem)
    _write_text(target, text)
    what = f"the example {args.example}" if args.example else "a commented template study"
    print(f"calibopt: wrote {what} to {target}; run it with: calibopt run {target}")
    return 0


def add_parser(sub) -> None:
    """Register the command and its options on the subcommand parser ``sub``."""
    ini = sub.add_parser("init", help="write a commented template study (or an example) to start from")
    ini.add_argument("file", nargs="?", help="the study YAML to write (never overwritten)")
    ini.add_argument("--example", help="write this example study instead of the template (see --list)")
    ini.add_argument("--list", action="store_true", help="list the example studies shipped with calibopt")
    ini.add_argument("--notebook", metavar="FILE", help="write the tutorial notebook (study to calibrated "
                                                        "spacecraft) here instead")
    ini.set_defaults(func=command)
