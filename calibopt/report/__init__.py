"""HTML and PDF reports; they read saved results and never simulate."""

from calibopt.report.design import write_design_report
from calibopt.report.study import write_reports

__all__ = ["write_design_report", "write_reports"]
