"""The study file's schema language: field kinds (a number, a quantity with its unit in the key, a choice, ...)
and the generic parser that checks a parsed YAML mapping against a schema, naming the path and the fix."""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from calibopt.errors import ConfigError
from calibopt.sections import (
    default_of,
)
from calibopt.timescales import parse_utc
from calibopt.units import ANGLE_UNITS, RATE_UNITS

# --------------------------------------------------------------------------- field kinds


@dataclass(frozen=True)
class Num:
    """A plain number; ``check`` returns an error text or None."""

    default: Any = None
    required: bool = False
    check: Callable[[float], str | None] | None = None
    integer: bool = False
    doc: str = ""


@dataclass(frozen=True)
class Quantity:
    """A number whose key ends in a unit suffix of ``units`` (converted to SI)."""

    units: dict[str, float]
    default: float | None = 0.0
    required: bool = False
    check: Callable[[float], str | None] | None = None
    many: bool = False  # a list of values
    #: the key without a unit suffix takes a list of mappings of this schema instead (per-stop records)
    records: dict[str, Any] | None = None


@dataclass(frozen=True)
class NumList:
    """A list of plain numbers, each checked; ``or_scalar``: one number stands for all ``length`` of them."""

    check: Callable[[float], str | None] | None = None
    or_scalar: bool = False
    length: int | None = None


@dataclass(frozen=True)
class Windows:
    """A list of time windows ``[[start, end], ...]`` in seconds (``design.data_gaps_s``): each start >= 0 and
    before its end; sorted, overlapping windows merged."""


@dataclass(frozen=True)
class UtcWindows:
    """A list of time windows ``[[start, end], ...]`` as ISO 8601 UTC texts (``design.data_gaps_utc``), read as
    ``(start, end)`` datetimes, each start before its end."""


@dataclass(frozen=True)
class YawRanges:
    """A list of yaw ranges ``[[from, to], ...]`` in degrees (``design.keep_out_yaw_deg``), each the arc from
    ``from`` counter-clockwise (increasing yaw) to ``to``, as ``(from [rad] in [0, 2 pi), width [rad])``."""


@dataclass(frozen=True)
class Choice:
    options: tuple[str, ...]
    default: str


@dataclass(frozen=True)
class Text:
    default: str | None = None


@dataclass(frozen=True)
class TextList:
    """A list of ``length`` texts (``orbit.tle``: the two lines of a two-line element set)."""

    length: int
    example: str = ""


@dataclass(frozen=True)
class Flag:
    """true or false."""

    default: bool = False


@dataclass(frozen=True)
class TextMap:
    """A mapping of names to text (``telemetry.columns``); ``or_text``: a single text is accepted too."""

    or_text: bool = False


def _positive(v: float) -> str | None:
    return None if v > 0 else "must be > 0"


def _non_negative(v: float) -> str | None:
    return None if v >= 0 else "must be >= 0"


def _at_least(lo: float, hi: float | None = None) -> Callable[[float], str | None]:
    """A check ``lo <= v`` (``<= hi`` when given)."""
    def check(v: float) -> str | None:
        if hi is None:
            return None if v >= lo else f"must be >= {lo:g}"
        return None if lo <= v <= hi else f"must be {lo:g}..{hi:g}"
    return check


_ANGLE, _RATE = ANGLE_UNITS, RATE_UNITS
#: No angle in a study exceeds this many turns (stops, anomalies and phases wrap; biases and noise are small): a
#: larger value (1e300 deg) flew garbage or froze the orbit's Kepler solver.
MAX_ANGLE_TURNS = 10
MAX_ANGLE_RAD = MAX_ANGLE_TURNS * 2.0 * math.pi
#: The sections whose angles wrap (yaws, orbit elements, phases); the sizes of errors and noise are physics checks.
WRAPPING_SECTIONS = ("maneuver.", "orbit.", "noise.ehs_periodic.")


def _D(cls: type, name: str) -> Any:
    """A section default as the YAML spells it (an Enum by its value)."""
    v = default_of(cls, name)
    return v.value if isinstance(v, Enum) else v



def _short(value: Any) -> str:
    """A value for an error message: its repr, cut to a readable length (a YAML alias bomb stays one line)."""
    import reprlib

    r = reprlib.Repr()
    r.maxstring, r.maxother, r.maxlist, r.maxdict, r.maxlevel = 60, 60, 6, 6, 3
    return r.repr(value)


def _number(value: Any, path: str, integer: bool) -> float:
    if isinstance(value, str):
        try:
            float(value)
        except ValueError:
            pass
        else:  # YAML 1.1 reads 1e-3 or 1.0e6 (no sign in the exponent) as text
            raise ConfigError(path, f"expected a number, got the text {value!r}",
                              "YAML reads exponents without a sign as text: write 1.0e+6, 1.0e-3 or 0.001")
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral, numbers.Real)):
        kind = "an integer" if integer else "a number"
        raise ConfigError(path, f"expected {kind}, got {_short(value)}", f"write {path.rsplit('.', 1)[-1]}: <{kind}>")
    if not isinstance(value, numbers.Integral):  # numpy scalars as Python's (np.int64, np.float32)
        value = float(value)
    if integer and (isinstance(value, float) and not value.is_integer()):
        raise ConfigError(path, f"expected an integer, got {_short(value)}", "use a whole number")
    if not math.isfinite(value):
        raise ConfigError(path, f"must be finite, got {_short(value)}", "use a finite number")
    return int(value) if integer else float(value)


def _match_quantity(key: str, spec: dict[str, Any]) -> tuple[str, float] | None:
    for base, kind in spec.items():
        if isinstance(kind, Quantity) and key.startswith(base + "_"):
            factor = kind.units.get(key[len(base) + 1:])
            if factor is not None:
                return base, factor
    return None


def _parse(data: Any, spec: dict[str, Any], path: str) -> dict[str, Any]:
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(path or "<top>", f"expected a mapping of keys, got {type(data).__name__}",
                          "indent the fields under this key")
    out: dict[str, Any] = {}
    seen_units: dict[str, str] = {}
    for key, value in data.items():
        p = f"{path}.{key}" if path else str(key)
        kind = spec.get(key)
        if isinstance(kind, Quantity) and kind.records is not None:
            if not isinstance(value, list) or not value or not all(isinstance(r, dict) for r in value):
                raise ConfigError(p, f"expected a list of stops, got {_short(value)}",
                                  f"write {key}: [{{yaw_deg: 0, dwell_s: 600}}, {{yaw_deg: 90, dwell_s: 600}}] "
                                  f"or {key}_deg: [0, 90] with dwell_s")
            if key in seen_units:
                raise ConfigError(p, f"{key} is given twice ({seen_units[key]} and {key})", "keep one form")
            seen_units[key] = str(key)
            out[key] = [_parse(r, kind.records, f"{p}[{i}]") for i, r in enumerate(value)]
        elif isinstance(kind, dict):
            out[key] = _parse(value, kind, p)
        elif isinstance(kind, Num):
            if value is None and (kind.default is not None or kind.required):
                raise ConfigError(p, "is empty (null)", f"give a value, or remove {key} for its default"
                                  + (f" ({kind.default:g})" if kind.default is not None else ""))
            out[key] = None if value is None else _number(value, p, kind.integer)
            if out[key] is not None and kind.check and (msg := kind.check(out[key])):
                raise ConfigError(p, f"{msg}, got {_short(value)}", "see docs/study-format.md")
        elif isinstance(kind, NumList):
            if kind.or_scalar and not isinstance(value, list):
                value = [value] * (kind.length or 1)
            if kind.length is not None and isinstance(value, list) and len(value) != kind.length:
                raise ConfigError(p, f"expected one number or {kind.length} (x, y, z), got {_short(value)}",
                                  f"write {key}: 200 or {key}: [200, 150, 250]")
            if not isinstance(value, list) or not value:
                raise ConfigError(p, f"expected a non-empty list of numbers, got {_short(value)}",
                                  f"write {key}: [0.5, 1, 2]")
            out[key] = [_number(x, f"{p}[{i}]", False) for i, x in enumerate(value)]
            for x in out[key]:
                if kind.check and (msg := kind.check(x)):
                    raise ConfigError(p, f"{msg}, got {_short(x)}")
        elif isinstance(kind, Windows):
            out[key] = _windows(value, p, key)
        elif isinstance(kind, UtcWindows):
            out[key] = _utc_windows(value, p, key)
        elif isinstance(kind, YawRanges):
            out[key] = _yaw_ranges(value, p, key)
        elif isinstance(kind, Choice):
            if value not in kind.options:
                raise ConfigError(p, f"must be one of {', '.join(kind.options)}, got {_short(value)}")
            out[key] = value
        elif isinstance(kind, TextList):
            if not (isinstance(value, list) and len(value) == kind.length and all(isinstance(x, str) for x in value)):
                raise ConfigError(p, f"expected a list of {kind.length} texts, got {_short(value)}",
                                  f"write {kind.example}" if kind.example else "quote each line")
            out[key] = list(value)
        elif isinstance(kind, Flag):
            if not isinstance(value, bool):
                raise ConfigError(p, f"expected true or false, got {_short(value)}", f"write {key}: true")
            out[key] = value
        elif isinstance(kind, TextMap):
            if kind.or_text and isinstance(value, str):
                out[key] = value
            elif isinstance(value, dict) and value and all(isinstance(k, str) and isinstance(x, str)
                                                           for k, x in value.items()):
                out[key] = dict(value)
            else:
                example = "{t_s: time_s, psi_p: yaw_deg, eps: roll_arcsec}" if key == "columns" else "deg"
                raise ConfigError(p, f"expected a mapping of names to text, got {_short(value)}",
                                  f"write {key}: {example}")
        elif isinstance(kind, Text):
            if not isinstance(value, str):
                raise ConfigError(p, f"expected text, got {_short(value)}", "quote the value")
            if any(ord(c) < 32 and c not in "\n\t" for c in value):
                raise ConfigError(p, f"contains control characters: {_short(value)}", "use printable text")
            out[key] = value
        elif (m := _match_quantity(str(key), spec)) is not None:
            base, factor = m
            q: Quantity = spec[base]
            if base in seen_units:
                raise ConfigError(p, f"{base} is given twice ({seen_units[base]} and {key})", "keep one unit")
            seen_units[base] = str(key)
            values = value if q.many else [value]
            if q.many and not isinstance(value, list):
                raise ConfigError(p, f"expected a list, got {_short(value)}", f"write {key}: [0, 90, 180, 270]")
            conv = [_number(v, f"{p}[{i}]" if q.many else p, False) * factor for i, v in enumerate(values)]
            if q.units is _ANGLE and p.startswith(WRAPPING_SECTIONS):  # (sizes elsewhere: the physics checks)
                for i, v in enumerate(conv):
                    if abs(v) > MAX_ANGLE_RAD:
                        where = f"{p}[{i}]" if q.many else p
                        raise ConfigError(where, f"{_short(values[i])} is more than {MAX_ANGLE_TURNS} turns",
                                          f"give an angle within +-{360 * MAX_ANGLE_TURNS} deg (a yaw, an anomaly "
                                          "or a phase wraps; a larger value can only be a mistake)")
            for v in conv:
                if q.check and (msg := q.check(v)):
                    raise ConfigError(p, f"{msg}, got {_short(value)}")
            out[base] = conv if q.many else conv[0]
        else:
            raise ConfigError(p, "unknown key", _suggest(str(key), spec))
    for key, kind in spec.items():
        p = f"{path}.{key}" if path else key
        if key in out:
            continue
        if isinstance(kind, dict):
            out[key] = _parse({}, kind, p)
        elif getattr(kind, "required", False):
            unit_hint = f"_<unit> with unit one of {', '.join(kind.units)}" if isinstance(kind, Quantity) else ""
            raise ConfigError(p, "is required", f"add {key}{unit_hint}")
        else:
            out[key] = getattr(kind, "default", None)
    return out


def _pairs(value: Any, p: str, fix: str, what: str, texts: bool = False) -> list[tuple[str, Any, Any]]:
    """The ``[x, y]`` pairs of a list (numbers, or texts with ``texts``), each with its path; a one-line error
    naming the entry otherwise."""
    if not isinstance(value, list):
        raise ConfigError(p, f"expected a list of [{what}] pairs, got {_short(value)}", fix)
    out = []
    for i, w in enumerate(value):
        pi = f"{p}[{i}]"
        if not (isinstance(w, list) and len(w) == 2 and (not texts or all(isinstance(x, str) for x in w))):
            raise ConfigError(pi, f"expected [{what}]" + (" as two quoted ISO 8601 times" if texts else "")
                              + f", got {_short(w)}", fix)
        out.append((pi, *(w if texts else (_number(x, pi, False) for x in w))))
    return out


def _windows(value: Any, p: str, key: str) -> list[tuple[float, float]]:
    """:class:`Windows`: the checked, sorted, merged ``(start, end)`` pairs [s]."""
    fix = f"write {key}: [[600, 780], [2000, 2150]] (start and end of each, seconds)"
    pairs = []
    for pi, a, b in _pairs(value, p, fix, "start, end"):
        if a < 0 or b <= a:
            raise ConfigError(pi, f"needs 0 <= start < end, got [{a:g}, {b:g}]", fix)
        pairs.append((a, b))
    return merge_windows(pairs)


def merge_windows(pairs) -> list[tuple[float, float]]:
    """``(start, end)`` windows sorted, the overlapping ones merged."""
    merged: list[tuple[float, float]] = []
    for a, b in sorted(pairs):
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(b, merged[-1][1]))
        else:
            merged.append((a, b))
    return merged


def _utc_windows(value: Any, p: str, key: str) -> list[tuple[Any, Any]]:
    """:class:`UtcWindows`: ``(start, end)`` UTC datetimes."""

    fix = f"write {key}: [['2026-12-18T10:10:00Z', '2026-12-18T10:15:00Z']] (ISO 8601 UTC start and end of each)"
    out = []
    for pi, ta, tb in _pairs(value, p, fix, "start, end", texts=True):
        try:
            a, b = parse_utc(ta, ""), parse_utc(tb, "")
        except ValueError:
            raise ConfigError(pi, f"{_short([ta, tb])} is not a pair of ISO 8601 UTC times", fix) from None
        if b <= a:
            raise ConfigError(pi, f"needs start < end, got {_short([ta, tb])}", fix)
        out.append((a, b))
    return out


def _yaw_ranges(value: Any, p: str, key: str) -> list[tuple[float, float]]:
    """:class:`YawRanges`: ``(from [rad] in [0, 2 pi), width [rad] in (0, 2 pi))`` per range."""
    fix = f"write {key}: [[60, 120], [350, 10]] (from and to of each range in degrees, increasing yaw)"
    out = []
    for pi, a, b in _pairs(value, p, fix, "from, to"):
        if max(abs(a), abs(b)) > 720:
            raise ConfigError(pi, f"[{a:g}, {b:g}] is more than two turns", "give yaws within +-720 deg")
        width = (b - a) % 360.0
        if width == 0.0:
            raise ConfigError(pi, f"[{a:g}, {b:g}] is empty or the whole circle",
                              "give a range narrower than 360 deg, from its lower to its upper yaw")
        out.append((math.radians(a % 360.0), math.radians(width)))
    return out


def _suggest(key: str, spec: dict[str, Any]) -> str:
    names = []
    for k, v in spec.items():
        names.append(f"{k}_<{'|'.join(v.units)}>" if isinstance(v, Quantity) else k)
    return "known keys here: " + ", ".join(names)
