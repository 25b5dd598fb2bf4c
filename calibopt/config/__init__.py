"""Study files (YAML): the one place that reads them, checks them and converts units.

The package by job: :mod:`.fields` (the schema language and the generic parser), :mod:`.schema` (every key),
:mod:`.builders` (the typed study, section by section), :mod:`.checks` (physics the study must allow),
:mod:`.loader` (YAML files).

Quantities carry their unit in the key: angles end in ``_rad``, ``_deg``,
``_arcmin`` or ``_arcsec``; rates in ``_rad_s``, ``_deg_s``, ``_deg_h`` or
``_arcsec_s``. Everything past this module is in rad, rad/s and s. Errors name
the YAML path and say how to fix it (:class:`calibopt.errors.ConfigError`).
See ``docs/study-format.md`` for every field.
"""

from calibopt.config.builders import (
    DEFAULT_BIAS_INSTABILITY_AVERAGING_TIME_S,
    GM_ADEV_PEAK_RATIO,
    GM_ADEV_PEAK_TAU_RATIO,
    study_from_dict,
)
from calibopt.config.checks import MAX_ATTITUDE_ERROR_DEG, MAX_EHS_NOISE_DEG, RK4_STABLE_LAMBDA_DT
from calibopt.config.fields import (
    Choice,
    Flag,
    Num,
    NumList,
    Quantity,
    Text,
    TextList,
    TextMap,
    UtcWindows,
    Windows,
    YawRanges,
)
from calibopt.config.loader import load_study, load_yaml, parse_yaml
from calibopt.config.schema import SCHEMA, SECOND_ORDER

__all__ = [
    "DEFAULT_BIAS_INSTABILITY_AVERAGING_TIME_S", "GM_ADEV_PEAK_RATIO", "GM_ADEV_PEAK_TAU_RATIO",
    "MAX_ATTITUDE_ERROR_DEG", "MAX_EHS_NOISE_DEG", "RK4_STABLE_LAMBDA_DT", "SCHEMA", "SECOND_ORDER",
    "Choice", "Flag", "Num", "NumList", "Quantity", "Text", "TextList", "TextMap", "UtcWindows", "Windows", "YawRanges",
    "load_study", "load_yaml", "parse_yaml", "study_from_dict",
]
