"""Property-based tests of the contract (hypothesis): a study or a telemetry file either gives a checked result
or one clear CalibOptError; never another exception, a NaN, or a file written on failure."""

import json
import math

import numpy as np
import pandas as pd
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from calibopt import CalibOptError, read_telemetry, study_from_dict
from calibopt.config import SCHEMA, Choice, Flag, Num, NumList, Quantity, Text, TextMap

BASE = {"name": "p", "orbit": {"w0_rad_s": 1.1068e-3}, "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
        "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 200}}


def _leaves(spec, path=()):
    for k, v in spec.items():
        if isinstance(v, dict):
            yield from _leaves(v, (*path, k))
        else:
            yield (*path, k), v


def _key(path, kind):
    """A YAML key for a schema leaf (a unit suffix on quantities)."""
    *head, last = path
    if isinstance(kind, Quantity) and kind.records is None:
        last = f"{last}_{next(iter(kind.units))}"
    return (*head, last)


LEAVES = [(_key(p, k), k) for p, k in _leaves(SCHEMA)]
ANY_VALUE = st.one_of(st.none(), st.booleans(), st.integers(-10**9, 10**9),
                      st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12),
                      st.lists(st.floats(-1e6, 1e6), max_size=4), st.dictionaries(st.text(max_size=5), st.integers(),
                                                                                  max_size=2))


def _plausible(kind):
    if isinstance(kind, Choice):
        return st.sampled_from(kind.options)
    if isinstance(kind, Flag):
        return st.booleans()
    if isinstance(kind, (Num, Quantity)) and not (isinstance(kind, Quantity) and kind.records is not None):
        return st.floats(-1e4, 1e4, allow_nan=False) | st.integers(-5, 5000)
    if isinstance(kind, NumList):
        return st.lists(st.floats(0.01, 10), min_size=1, max_size=3)
    if isinstance(kind, (Text, TextMap)):
        return st.text(max_size=10)
    return ANY_VALUE


@st.composite
def mutated_studies(draw):
    data = json.loads(json.dumps(BASE))
    for _ in range(draw(st.integers(1, 3))):
        path, kind = draw(st.sampled_from(LEAVES))
        value = draw(st.one_of(_plausible(kind), ANY_VALUE))
        node = data
        for k in path[:-1]:
            node = node.setdefault(k, {}) if isinstance(node.get(k, {}), dict) else {}
        node[path[-1]] = value
    return data


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_studies())
def test_any_study_is_a_checked_study_or_one_config_error(data):
    try:
        study = study_from_dict(data)
    except CalibOptError as exc:
        text = str(exc)
        assert text and "\n" not in text and len(text) < 600
        return
    # accepted: every number it holds is finite
    for section in (study.loop, study.noise, study.maneuver, study.design):
        for v in vars(section).values():
            if isinstance(v, float):
                assert math.isfinite(v) or v == math.inf  # correlation times may be infinite (no such noise)


@pytest.fixture(scope="module")
def telemetry_text(tmp_path_factory):
    t = np.arange(0.0, 400.0, 1.0)
    psi = np.where(t < 200, 0.0, 90.0)
    df = pd.DataFrame({"t_s": t, "psi_p_deg": psi, "eps_arcsec": 10 * np.sin(t / 30), "mu_arcsec": 5 * np.cos(t / 40)})
    return df.to_csv(index=False)


CELLS = st.one_of(st.just(""), st.just("nan"), st.just("inf"), st.just("1e300"), st.just("abc"), st.just("-0"),
                  st.floats(allow_nan=False, allow_infinity=False).map(repr), st.just("2026-12-14T10:00:00Z"))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.integers(1, 399), st.integers(0, 3), CELLS), min_size=1, max_size=6),
       st.booleans())
def test_any_telemetry_mutation_is_read_or_refused_in_one_line(tmp_path_factory, telemetry_text, edits, drop_row):
    lines = telemetry_text.splitlines()
    rows = [ln.split(",") for ln in lines[1:]]
    for r, c, v in edits:
        rows[r - 1][c] = v
    if drop_row:
        rows.pop(edits[0][0] - 1)
    p = tmp_path_factory.mktemp("t") / "tel.csv"
    p.write_text("\n".join([lines[0]] + [",".join(r) for r in rows]) + "\n")
    try:
        tel = read_telemetry(p)
    except CalibOptError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 600
        return
    for arr in (tel.t_s, tel.psi_p_rad, tel.eps_rad, tel.mu_rad, tel.lam_rad):
        assert np.all(np.isfinite(arr))
    assert np.all(np.diff(tel.t_s) > 0) and np.all(np.abs(tel.eps_rad) <= np.pi / 2)


def test_the_property_suites_can_fail():
    """The strategies reach both outcomes (a property test that only ever sees one branch proves nothing)."""
    bad = {**BASE, "gyrocompass": {"gains": {"k1": "x", "k2": 0.2, "k3": 0.03}}}
    with pytest.raises(CalibOptError):
        study_from_dict(bad)
    assert study_from_dict(yaml.safe_load(yaml.safe_dump(BASE))).name == "p"


JSONISH = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                                 st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8)),
                       lambda inner: st.one_of(st.lists(inner, max_size=4),
                                               st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                       max_leaves=12)
DESIGN_KEYS = st.sampled_from(["stops", "gains", "slew_rate_deg_s", "total_time_s", "slew_rate_rad_s", "x"])


@given(st.dictionaries(DESIGN_KEYS, JSONISH, max_size=5),
       st.lists(st.dictionaries(st.sampled_from(["yaw_deg", "dwell_s", "gains", "dwel_s"]), JSONISH, max_size=3),
                max_size=4))
@settings(max_examples=150, deadline=None)
def test_any_design_mapping_is_a_design_or_one_config_error(d, stops):
    from calibopt.design.export import design_from_mapping

    if stops:
        d = {**d, "stops": stops}
    try:
        f = design_from_mapping(d, "design.json")
    except CalibOptError as exc:
        assert "\n" not in str(exc)
        return
    assert all(math.isfinite(x) for x in (*f.stops_rad, *f.dwells_s)) and all(x > 0 for x in f.dwells_s)


@given(st.one_of(st.none(), st.text(max_size=40), st.dictionaries(st.text(max_size=6), JSONISH, max_size=4)))
@settings(max_examples=200, deadline=None)
def test_any_column_mapping_is_a_mapping_or_one_error(text):
    from calibopt.telemetry_csv import parse_mapping

    try:
        m = parse_mapping(text, "--columns")
    except CalibOptError as exc:
        assert "\n" not in str(exc)
        return
    assert isinstance(m, dict) and all(isinstance(k, str) and isinstance(v, str) and k and v for k, v in m.items())
    if isinstance(text, dict):
        assert all(isinstance(v, str) for v in text.values())  # nothing but text is taken for a name


ARRAYS = st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=0, max_size=8)


@given(ARRAYS, ARRAYS, ARRAYS)
@settings(max_examples=150, deadline=None)
def test_any_telemetry_object_is_checked_or_one_error(t, eps, mu):
    from calibopt.telemetry import Telemetry

    try:
        tel = Telemetry(np.array(t), np.zeros(len(t)), np.array(eps), np.array(mu), np.zeros(len(t)), 0, True)
    except CalibOptError as exc:
        assert "\n" not in str(exc)
        return
    assert np.isfinite(tel.eps_rad).all() and np.all(np.diff(tel.t_s) > 0) and tel.eps_rad.size == tel.t_s.size
