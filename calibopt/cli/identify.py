"""``calibopt identify``: which errors a maneuver or a telemetry file can determine, and the predicted accuracy."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import calibopt
from calibopt import guards
from calibopt.calibration import design_telemetry
from calibopt.cli._common import (
    _force_option,
    _memory_option,
    _read_design_said,
    _read_telemetry,
    _telemetry_options,
)
from calibopt.design.export import with_design
from calibopt.design.run import predict
from calibopt.errors import CalibOptError
from calibopt.outputs import check_json_target as _check_json_target
from calibopt.outputs import write_json as _write_json
from calibopt.progress import stage


def command(args: argparse.Namespace) -> int:
    if args.telemetry is not None and args.design is not None:
        raise CalibOptError("give --telemetry or --design, not both")
    need = args.telemetry is None and args.design is None
    study = calibopt.load_study(args.study, need_maneuver=need)
    inputs = [Path(args.study)] + [Path(a) for a in (args.design, args.telemetry) if a is not None]
    _check_json_target(args.json, inputs, args.force)
    inputs = [Path(args.study)]
    if args.design is not None:
        study = with_design(study, _read_design_said(args.design))
        inputs.append(Path(args.design))

    if args.telemetry is not None:
        tel = _read_telemetry(args, study)
        inputs.append(Path(args.telemetry))
        guards.check(guards.telemetry_estimate(tel, study.estimation_spec()), args.max_memory,
                     "the analysis of this telemetry", "analyse a shorter span of telemetry at a time")
    else:
        guards.check(guards.run_estimate(study), args.max_memory, "the analysis of this maneuver",
                     "check the maneuver's dwells and slew rate (its flight and its fit must fit in memory), or "
                     "raise simulation.dt_s")
        tel = design_telemetry(study)

    stage(f"identify: the information of {tel.t_s.size} samples over {tel.t_s[-1] - tel.t_s[0]:.0f} s "
          "(the estimator's filter at the zero-error point: a few seconds per 10,000 samples; a model not in the "
          "compiled cache adds its compile once)")
    t0 = time.perf_counter()
    result = calibopt.identify(study, tel)
    stage(f"identify: analysed in {time.perf_counter() - t0:.1f} s")
    if args.telemetry is None:
        stage("identify: the predicted accuracy (the same filter with the study's noise)")
        stops_ok = not result["stops_combinations"]["n_unobservable"]
        result.update(predict(study) if stops_ok else {"predicted_note": "not predicted: the stops cannot determine "
                                                                          "the five combinations"})
    _write_json(result, args.json, inputs, args.force)
    stops, full = result["stops_combinations"], result["full_set"]
    print(f"calibopt: stops at {', '.join(f'{a:.1f}' for a in result['stop_angles_deg'])} deg; "
          f"full set: {full['n_unobservable']} unobservable direction(s): {'; '.join(full['unobservable_directions'])}"
          f"; five combinations: " + ("all determined by the stops" if not stops["n_unobservable"] else
                                      "NOT determined: " + "; ".join(stops["unobservable_directions"])))
    return 0 if not stops["n_unobservable"] else 3


def add_parser(sub) -> None:
    """Register the command and its options on the subcommand parser ``sub``."""
    idn = sub.add_parser("identify", help="which errors a maneuver (study) or a telemetry file can determine")
    _force_option(idn, "--json")
    idn.add_argument("study", help="study YAML (its maneuver is analysed unless --telemetry is given)")
    idn.add_argument("--telemetry", help="analyse this telemetry CSV's yaw program instead")
    idn.add_argument("--design", help="analyse this design.json's maneuver (and predict its accuracy)")
    idn.add_argument("--json", help="write the analysis here (default: print it)")
    _telemetry_options(idn)
    _memory_option(idn)
    idn.set_defaults(func=command)
