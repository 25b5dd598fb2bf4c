"""Identifiability: which instrument errors a maneuver (a design or a telemetry file) can determine.

Two analyses, both from CasADi's exact derivatives of the model:

* **dynamic Fisher information** of the full parameter set ``(phi_gamma, phi_theta,
  delta_x, delta_y, delta_z, Dx, Dy, Dz)`` (eqs. 10, 11; the EHS mounting ``rho`` enters
  only through ``phi = rho + e``, and ``rho_y`` not at all) along the maneuver's own yaw
  program, every sample, transients and slews included, with the initial state
  marginalised and the spec's noise model as weights. Its SVD (in angle-equivalent
  units, rates divided by ``w0``) names the unobservable directions: for any maneuver
  they contain the three directions of eq. (15), ``delta + (dx, 0, dz) in phi`` (a
  gyro-axis misalignment is indistinguishable from a body attitude offset);
* **stop (steady-state) rank**: the steady correction signals ``(eps, mu)`` of every stop,
  ``G(psi)`` of the linear model (:mod:`calibopt.model.linear`, the paper's Table 1 for
  any angle). A combination that the stops cannot determine is only seen through
  transients and slews, where the gyro scale factors and the stabilisation dynamics
  (left out of the paper's model) enter at full size; calibopt does not call such a
  combination identifiable. Stops at 0 and 180 deg only leave ``Dx`` and ``ehs_pitch``
  undetermined, as the paper's eq. (14) implies.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from calibopt.blas import one_blas_thread
from calibopt.errors import IdentifiabilityError
from calibopt.estimation.linear_solve import ReducedRows, solve_step
from calibopt.estimation.nullspace import name_directions, unobservable
from calibopt.estimation.problem import make_problem, natural_scale, nuisance_keys, param_map, reset_problem
from calibopt.model.gyrocompass import build_model
from calibopt.model.linear import linearise
from calibopt.model.names import COMBO_KEYS, FULL_KEYS
from calibopt.sections import EstimationSpec, Study, as_spec
from calibopt.sim.simulator import initial_state
from calibopt.telemetry import Telemetry
from calibopt.units import yaw_deg_text

#: Two stops are the same position if their yaw differs by less than this [deg].
SAME_STOP_DEG = 0.01


@dataclass(frozen=True)
class Directions:
    """Relative singular values (descending) and named null directions of an information matrix."""

    keys: tuple[str, ...]
    relative_singular_values: np.ndarray
    null_vectors: np.ndarray  # (n_keys, n_null)

    @property
    def n_unobservable(self) -> int:
        return int(self.null_vectors.shape[1])

    def names(self) -> list[str]:
        return name_directions(self.null_vectors, self.keys)

    def involved(self) -> list[str]:
        """Keys with a large component in some null direction."""
        out = set()
        for v in self.null_vectors.T:
            out |= {self.keys[i] for i in np.flatnonzero(np.abs(v) > 0.2 * np.max(np.abs(v)))}
        return sorted(out, key=self.keys.index)

    def as_dict(self) -> dict[str, Any]:
        return {"keys": list(self.keys), "relative_singular_values": self.relative_singular_values.tolist(),
                "n_unobservable": self.n_unobservable, "unobservable_directions": self.names()}


def stop_angles_rad(tel: Telemetry) -> list[float]:
    """Distinct yaw angles of the telemetry's stops (first occurrence order)."""
    out: list[float] = []
    for first, _ in tel.stop_segments():
        a = float(np.mod(tel.psi_p_rad[first], 2 * np.pi))
        if all(abs((np.rad2deg(a - b) + 180) % 360 - 180) > SAME_STOP_DEG for b in out):
            out.append(a)
    return out


def steady_state_directions(angles_rad: list[float], spec: EstimationSpec,
                            keys: tuple[str, ...] = COMBO_KEYS, gains: list | None = None) -> Directions:
    """Null directions of the stops' steady signals ``(eps, mu) = G(psi) e`` over ``keys``.

    ``gains``: the gains of each stop (default: the loop's for all).
    """
    spec = as_spec(spec)
    gains = gains or [spec.loop.gains] * len(angles_rad)
    T = param_map(keys)
    rows = [linearise(a, g.k1, g.k2, g.k3, spec.loop.w0_rad_s).G[:2] @ T for a, g in zip(angles_rad, gains)]
    J = np.vstack(rows) * natural_scale(keys, spec.loop.w0_rad_s) if rows else np.zeros((1, len(keys)))
    return _directions(J, keys)


def _directions(J: np.ndarray, keys: tuple[str, ...]) -> Directions:
    rel, null = unobservable(J, keys)
    return Directions(keys, rel, null)


def fisher_information(tel: Telemetry, spec: EstimationSpec, keys: tuple[str, ...] = FULL_KEYS,
                       stops_only: bool = False) -> np.ndarray:
    """Fisher information of ``keys`` (initial state marginalised) along the telemetry's yaw program;
    ``stops_only``: of the ``reset`` problem (slews unused, the loop state free at every stop)."""
    r22 = _information_factor(tel, as_spec(spec), keys, stops_only)
    return r22.T @ r22


@one_blas_thread()
def _information_factor(tel: Telemetry, spec: EstimationSpec, keys: tuple[str, ...],
                        stops_only: bool = False) -> np.ndarray:
    """Triangular ``R`` with ``R^T R`` the marginal Fisher information of ``keys``.

    The loop is linearised about the nominal trajectory (zero instrument errors, the body on
    the program), so this is the information of the maneuver, not of one noise realisation.
    Units are angle-equivalent (:func:`natural_scale`); weights from the spec's noise.
    """
    nominal = tel.nominal()
    # the nuisance parameters the estimator carries (scale factors, the loop) with their priors, marginalised
    nuis = tuple(k for k in nuisance_keys(spec) if k not in keys)
    prob = (reset_problem if stops_only else make_problem)(nominal, spec, nuis + keys)
    model = build_model(spec.loop.stabilisation, spec.loop.onboard_kinematics)
    starts = [initial_state(model, float(prob.grid.psi_rad[j])) for j in (0, *prob.reset_nodes)]
    rows = prob.rows(np.zeros(len(prob.keys)), starts, reduce=True, keep_rows=False)
    n_th = rows.n_theta if isinstance(rows, ReducedRows) else rows[1].shape[2]
    n_nuis = n_th - len(keys)
    prior = None
    if nuis:
        A_p = np.zeros((len(nuis), n_th))
        A_p[np.arange(len(nuis)), n_nuis - len(nuis) + np.arange(len(nuis))] = 1.0 / np.asarray(prob.prior_sigma)
        prior = (A_p, np.zeros(len(nuis)))
    # the parameters' block of the R factor of the column-scaled rows and priors, nuisance marginalised: the
    # solver's own reduction (no copy of the rows)
    return solve_step(rows, n_nuis, natural_scale(keys, spec.loop.w0_rad_s), None, None, "l2", 1.0, prior).r22_nat


def dynamic_directions(tel: Telemetry, spec: EstimationSpec, keys: tuple[str, ...] = FULL_KEYS) -> Directions:
    """SVD of :func:`fisher_information`: the unobservable directions of the maneuver."""
    return _directions(_information_factor(tel, as_spec(spec), keys), keys)


def _stop_directions(tel: Telemetry, spec: EstimationSpec) -> tuple[list[float], Directions]:
    """Distinct stop angles and the stop-rank analysis (every stop with its own gains when they differ)."""
    angles = stop_angles_rad(tel)
    if spec.stop_gains is None:
        return angles, steady_state_directions(angles, spec)
    segs = tel.stop_segments()
    per_stop = [float(tel.psi_p_rad[first]) for first, _ in segs]
    return angles, steady_state_directions(per_stop, spec, gains=spec.gains_of_stops(len(segs)))


def require_stop_identifiable(tel: Telemetry, spec: EstimationSpec) -> Directions:
    """Raise :class:`calibopt.errors.IdentifiabilityError` naming the combinations the stops cannot determine."""
    angles, d = _stop_directions(tel, as_spec(spec))
    if d.n_unobservable:
        names = d.involved()
        raise IdentifiabilityError(
            f"the telemetry's stops (yaw {', '.join(yaw_deg_text(np.rad2deg(a), 1) for a in angles)} deg) cannot "
            "estimate "
            + ", ".join(names) + " (unobservable: " + "; ".join(d.names()) + "); add stops at other yaw angles, "
            "e.g. 0, 90, 180, 270 deg", names)
    return d


def analyse(tel: Telemetry, spec: EstimationSpec | Study, full: bool = True) -> dict[str, Any]:
    """Both analyses for a telemetry file (or a design's noise-free telemetry)."""
    spec = as_spec(spec)
    angles, stops = _stop_directions(tel, spec)
    out: dict[str, Any] = {
        "stop_angles_deg": [float(np.rad2deg(a)) for a in angles],
        "stops_combinations": stops.as_dict(),
    }
    if full:
        out["full_set"] = dynamic_directions(tel, spec).as_dict()
    return out
