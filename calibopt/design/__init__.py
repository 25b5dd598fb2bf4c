"""Optimal design of the calibration maneuver (:mod:`.run` runs a design study)."""

from calibopt.design.export import design_json
from calibopt.design.maneuvers import four_position_fitted
from calibopt.design.run import problem_from_study, run_design

__all__ = ["design_json", "four_position_fitted", "problem_from_study", "run_design"]
