"""Telemetry as a ground segment writes it: other column names, units, ISO-8601 times, empty cells, jitter."""

import json

import numpy as np
import pandas as pd
import pytest
import yaml

from calibopt import TelemetryError, estimate, read_telemetry, simulate_telemetry, study_from_dict
from calibopt.cli import main
from calibopt.telemetry_csv import write_telemetry
from calibopt.units import ARCSEC, DEG

STUDY = {"name": "tel", "seed": 7, "orbit": {"w0_rad_s": 1.1068e-3},
         "gyrocompass": {"gains": {"k1": 0.03, "k2": 0.2, "k3": 0.03}},
         "errors": {"ehs": {"bias_roll_deg": 0.1, "bias_pitch_deg": -0.05},
                    "gyro": {"drift_x_deg_h": 0.05, "drift_y_deg_h": -0.03, "drift_z_deg_h": 0.02,
                             "misalignment_z_arcmin": 1.0}},
         "noise": {"ehs_sample_period_s": 1.0, "ehs_white_deg": 0.02},
         "maneuver": {"stops_deg": [0, 90, 180, 270], "dwell_s": 400, "slew_rate_deg_s": 1.0},
         "calibration": {"passes": 1, "verify_s": 300}}


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    d = tmp_path_factory.mktemp("tel")
    study = study_from_dict(STUDY)
    tel = simulate_telemetry(study)[0]
    canonical = d / "canonical.csv"
    write_telemetry(canonical, tel.t_s, tel.psi_p_rad, tel.eps_rad, tel.mu_rad, tel.lam_rad)
    (d / "study.yaml").write_text(yaml.safe_dump(STUDY))
    return d, study, tel, estimate(read_telemetry(canonical), study)


def _ground_segment(tel, jitter_s=0.0, empty_every=0, iso=False, seed=1):
    rng = np.random.default_rng(seed)
    t = tel.t_s + rng.uniform(-jitter_s, jitter_s, tel.t_s.size)
    df = pd.DataFrame({"yaw_deg": tel.psi_p_rad / DEG, "roll_arcsec": tel.eps_rad / ARCSEC,
                       "pitch_arcsec": tel.mu_rad / ARCSEC})
    if iso:
        t0 = pd.Timestamp("2026-12-14T10:00:00Z")
        df.insert(0, "time_utc", [(t0 + pd.Timedelta(seconds=float(x))).strftime("%Y-%m-%dT%H:%M:%S.%fZ") for x in t])
    else:
        df.insert(0, "time_s", t)
    if empty_every:
        df.loc[df.index[5::empty_every], "roll_arcsec"] = np.nan  # pandas writes NaN as an empty cell
    return df


def test_mapped_columns_iso_times_and_jitter_give_the_canonical_answer(flown, tmp_path):
    d, study, tel, ref = flown
    df = _ground_segment(tel, jitter_s=0.01, iso=True)
    path = tmp_path / "gs.csv"
    df.to_csv(path, index=False)
    with pytest.raises(TelemetryError, match=r"not on the loop's sample grid.*--time-tolerance"):
        estimate(read_telemetry(path, columns="t_s=time_utc,psi_p=yaw_deg,eps=roll_arcsec,mu=pitch_arcsec"), study)
    g = read_telemetry(path, columns={"t_s": "time_utc", "psi_p": "yaw_deg", "eps": "roll_arcsec",
                                      "mu": "pitch_arcsec"}, time_tolerance_s=0.02, sample_period_s=1.0)
    assert 0.005 < g.time_snapped_max_s <= 0.0101
    np.testing.assert_allclose(np.diff(g.t_s), np.diff(tel.t_s), atol=1e-9)
    np.testing.assert_allclose(g.eps_rad, tel.eps_rad, rtol=1e-12)
    est = estimate(g, study)
    for k, v in ref.corrections.items():
        assert est.corrections[k] == pytest.approx(v, rel=1e-6, abs=1e-12 if k.endswith("_rad_s") else 1e-9), k


def test_cli_estimate_empty_cells_other_names_jitter(flown, tmp_path, capsys):
    d, study, tel, ref = flown
    path = tmp_path / "gs.csv"
    _ground_segment(tel, jitter_s=0.01, empty_every=50).to_csv(path, index=False)
    out = tmp_path / "est.json"
    code = main(["estimate", str(path), "--config", str(d / "study.yaml"), "--json", str(out),
                 "--columns", "t_s=time_s,psi_p=yaw_deg,eps=roll_arcsec,mu=pitch_arcsec", "--time-tolerance", "0.02"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "row(s) with one of eps, mu recorded: lsq uses that reading" in err and "snapped" in err
    res = json.loads(out.read_text())
    assert res["status"] == "ok"
    for k in ("ehs_roll_rad", "ehs_pitch_rad"):  # the same data less 2 % of the rows: within a sigma
        assert abs(res["corrections"][k] - ref.corrections[k]) < ref.sigma[k], k
    # beyond the tolerance: one line naming the worst row, nothing written
    out2 = tmp_path / "est2.json"
    code = main(["estimate", str(path), "--config", str(d / "study.yaml"), "--json", str(out2),
                 "--columns", "t_s=time_s,psi_p=yaw_deg,eps=roll_arcsec,mu=pitch_arcsec", "--time-tolerance", "0.002"])
    err = capsys.readouterr().err
    assert code == 2 and not out2.exists()
    assert "more than --time-tolerance 0.002 s" in err and "the worst, t_s =" in err


def test_units_option_and_study_section(flown, tmp_path):
    d, study, tel, ref = flown
    df = pd.DataFrame({"t_s": tel.t_s, "yaw": tel.psi_p_rad / DEG, "roll": tel.eps_rad / DEG,
                       "pitch": tel.mu_rad / DEG})
    path = tmp_path / "u.csv"
    df.to_csv(path, index=False, float_format="%.17g")
    cols = {"psi_p": "yaw", "eps": "roll", "mu": "pitch"}
    with pytest.raises(TelemetryError, match="has no unit suffix.*--units"):
        read_telemetry(path, columns=cols)
    g = read_telemetry(path, columns=cols, units="deg")
    np.testing.assert_allclose(g.mu_rad, tel.mu_rad, rtol=1e-12)
    g2 = read_telemetry(path, columns="yaw=psi_p,roll=eps,pitch=mu", units="psi_p=deg,eps=deg,mu=deg")
    np.testing.assert_array_equal(g2.eps_rad, g.eps_rad)
    s = study_from_dict({**STUDY, "telemetry": {"columns": cols, "units": "deg"}})
    np.testing.assert_array_equal(s.telemetry.read(path).eps_rad, g.eps_rad)
    with pytest.raises(TelemetryError, match="not an angle unit"):
        read_telemetry(path, columns=cols, units="furlong")
    with pytest.raises(TelemetryError, match="does not have"):
        read_telemetry(path, columns={"eps": "roll_deg"})
    with pytest.raises(Exception, match="telemetry.columns"):
        study_from_dict({**STUDY, "telemetry": {"columns": ["t_s"]}})


def test_the_numeric_reader_equals_the_cell_by_cell_reader(tmp_path):
    """A long file is read by pandas' numeric parser (issue 12: 1,000,000 rows without a string per cell); it
    must give the cell-by-cell reader's values bit for bit, missing cells included, and hand unusual files to it."""
    from calibopt import telemetry_csv as tm

    rng = np.random.default_rng(3)
    n = 5000
    x = rng.standard_normal((n, 4)) * 10.0 ** rng.integers(-9, -1, (n, 4))
    lines = ["t_s,psi_p_deg,eps_arcsec,mu_rad,extra"]
    for i in range(n):
        cells = [f"{0.1 * i:.17g}", f"{x[i, 0]:.17g}", f"{x[i, 1]:.9g}", f"{x[i, 2]:.17g}", "text"]
        if i % 97 == 5:
            cells[2] = ["", "nan", "NA", "null"][i % 4]
        lines.append(",".join(cells))
    path = tmp_path / "tel.csv"
    path.write_text("\n".join(lines) + "\n")
    cols = tm._resolve_columns(["t_s", "psi_p_deg", "eps_arcsec", "mu_rad", "extra"], {}, {}, path)
    fast = tm._read_numeric(path, cols)
    checked = tm._read_checked(path, cols)
    assert fast is not None
    np.testing.assert_array_equal(fast[1], checked[1])
    assert fast[1].sum() == len(range(5, n, 97))
    for k in checked[0]:
        np.testing.assert_array_equal(fast[0][k], checked[0][k])
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines[:10] + ["1.0,0,abc,0,text"]) + "\n")
    assert tm._read_numeric(bad, cols) is None
    with pytest.raises(TelemetryError, match="row 11, column eps_arcsec: 'abc' is not a number"):
        tm.read_telemetry(bad)


def _time_file(tmp_path, name, stamps):
    n = len(stamps)
    df = pd.DataFrame({name: stamps, "psi_p_rad": np.zeros(n), "eps_rad": np.full(n, 1e-4), "mu_rad": np.zeros(n)})
    path = tmp_path / f"{name}.csv"
    df.to_csv(path, index=False)
    return path


def test_utc_tai_and_gps_time_stamps_keep_the_epoch_and_count_leap_seconds(tmp_path):
    """Leap seconds from astropy.time: a UTC span across 2016-12-31T23:59:60 counts it (with the 23:59:60 row, or
    without it); TAI and GPS stamps have none, and give the first row's instant in UTC (TAI - UTC = 37 s since
    2017, GPS = TAI - 19 s)."""
    leap = ["2016-12-31T23:59:58Z", "2016-12-31T23:59:59Z", "2016-12-31T23:59:60Z", "2017-01-01T00:00:00Z",
            "2017-01-01T00:00:01Z"]
    tel = read_telemetry(_time_file(tmp_path, "t_utc", leap))
    np.testing.assert_allclose(tel.t_s, [0, 1, 2, 3, 4], atol=1e-6)
    assert tel.epoch_utc == "2016-12-31T23:59:58.000Z" and tel.time_scale == "utc"
    skip = [leap[0], leap[1], leap[3], leap[4]]  # the leap second itself not sampled: still a 2 s step
    np.testing.assert_allclose(read_telemetry(_time_file(tmp_path, "time_utc", skip)).t_s, [0, 1, 3, 4], atol=1e-6)
    tai = read_telemetry(_time_file(tmp_path, "t_tai", ["2026-12-18T10:00:37.000", "2026-12-18T10:00:38.000"]))
    assert tai.epoch_utc == "2026-12-18T10:00:00.000Z" and list(tai.t_s) == [0.0, 1.0]
    gps = read_telemetry(_time_file(tmp_path, "t_gps", ["2026-12-18T10:00:18.000", "2026-12-18T10:00:18.500"]))
    assert gps.epoch_utc == "2026-12-18T10:00:00.000Z" and list(gps.t_s) == [0.0, 0.5]
    from astropy.time import Time

    g0 = float(Time("2026-12-18T10:00:00", scale="utc").gps)
    sec = read_telemetry(_time_file(tmp_path, "t_gps_s", [g0, g0 + 1.0, g0 + 2.0]))
    assert sec.epoch_utc == "2026-12-18T10:00:00.000Z" and sec.time_scale == "gps"
    np.testing.assert_allclose(sec.t_s, [0, 1, 2], atol=1e-6)
    # a mapped column of another name takes --time-scale; relative seconds have no epoch
    other = _time_file(tmp_path, "clock", ["2026-12-18T10:00:37", "2026-12-18T10:00:38"])
    assert read_telemetry(other, columns="t_s=clock", time_scale="tai").epoch_utc == "2026-12-18T10:00:00.000Z"
    assert read_telemetry(other, columns="t_s=clock").epoch_utc == "2026-12-18T10:00:37.000Z"  # ISO: UTC
    assert read_telemetry(_time_file(tmp_path, "t_s", [0.0, 1.0])).epoch_utc is None
    with pytest.raises(TelemetryError, match="ambiguous"):
        read_telemetry(_time_file(tmp_path, "t_tai", [100.0, 101.0]))
