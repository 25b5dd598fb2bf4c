"""The least-squares problem: parameter maps, the nuisance initial state, the grid and noise of one telemetry file.

:class:`Problem` holds what one Gauss-Newton fit needs (grid, filter noise, model functions,
parameter set, reset nodes); it is not changed by a fit (:func:`calibopt.estimation.gauss_newton.gauss_newton`
works on its own copy when it drops outliers).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from calibopt.errors import TelemetryError
from calibopt.estimation import kalman
from calibopt.estimation.grid import Grid, build_grid, sample_period_from
from calibopt.estimation.sample_map import jacobians_along, reference_trajectory, sample_functions
from calibopt.model.frames import quat_left_jacobian, quat_retract
from calibopt.model.gyrocompass import (
    ERROR_NAMES,
    LOOP_PARAM_NAMES,
    PARAM_INDEX,
    Stabilisation,
    build_model,
    estimable_names,
)
from calibopt.model.names import COMBO_KEYS, MISALIGNMENT_KEYS, SCALE_FACTOR_KEYS
from calibopt.sections import EstimationSpec
from calibopt.sim.simulator import initial_state
from calibopt.telemetry import Telemetry
from calibopt.units import ARCSEC, yaw_deg_text

_MODEL_COLUMN = {
    "ehs_roll_rad": "ehs_bias_roll_rad", "ehs_pitch_rad": "ehs_bias_pitch_rad",
    "phi_gamma_rad": "ehs_bias_roll_rad", "phi_theta_rad": "ehs_bias_pitch_rad",
}
#: A gyro-axis misalignment estimated as nuisance moves the EHS bias of its combination with it (eq. 15:
#: ``ehs_roll = phi_gamma - delta_x``, ``ehs_pitch = phi_theta - delta_z``), so that the five combinations keep
#: their meaning: the nuisance direction is the one that is unobservable to first order, seen only through the
#: second-order terms (misalignment times the EHS biases, the attitude and the slew rate).
MISALIGNMENT_NUISANCE = {"misalignment_nuisance_x_rad": ("gyro_misalignment_x_rad", "ehs_bias_roll_rad"),
                         "misalignment_nuisance_y_rad": ("gyro_misalignment_y_rad",),
                         "misalignment_nuisance_z_rad": ("gyro_misalignment_z_rad", "ehs_bias_pitch_rad")}
#: Minimum samples per stop for least squares.
MIN_STOP_SAMPLES = 3
#: Weight unit when the spec gives no noise model (the variance is then estimated from residuals).
UNIT_SIGMA_RAD = ARCSEC


def param_map(keys: tuple[str, ...], stabilisation: Stabilisation | str = Stabilisation.IDEAL,
              columns: tuple[str, ...] | None = None) -> np.ndarray:
    """``(n_cols, len(keys))``: increments of the model parameters ``columns`` (default: every estimable one,
    :func:`estimable_names`: the 14 instrument errors, and the loop's two with finite stabilisation) per
    estimated parameter."""
    names = columns or estimable_names(stabilisation)
    T = np.zeros((len(names), len(keys)))
    for j, key in enumerate(keys):
        for col in MISALIGNMENT_NUISANCE.get(key, (_MODEL_COLUMN.get(key, key),)):
            T[names.index(col), j] = 1.0
    return T


_DRIFTS = tuple(f"gyro_drift_{a}_rad_s" for a in "xyz")


def jacobian_columns(keys: tuple[str, ...], stabilisation: Stabilisation | str) -> tuple[str, ...]:
    """The model parameters a problem of ``keys`` needs Jacobians for: those the keys move, and the drifts
    (the gyro bias-instability states act through them, :func:`kalman.innovation_rows`), in estimable order."""
    need = {c for k in keys for c in MISALIGNMENT_NUISANCE.get(k, (_MODEL_COLUMN.get(k, k),))} | set(_DRIFTS)
    return tuple(n for n in estimable_names(stabilisation) if n in need)


def full_to_combos() -> np.ndarray:
    """``(5, 8)``: the combinations as linear functions of the full set (eqs. 10, 14, 15)."""
    A = np.zeros((5, 8))
    A[0, 0], A[0, 2] = 1.0, -1.0
    A[1, 1], A[1, 4] = 1.0, -1.0
    A[2, 5] = A[3, 6] = A[4, 7] = 1.0
    return A


def natural_scale(keys: tuple[str, ...], w0_rad_s: float) -> np.ndarray:
    """Angle-equivalent unit of each parameter: 1 rad for angles, ``w0`` rad/s for rates.

    A drift ``D`` moves the steady attitude by about ``D / w0`` (eq. 12), so this makes
    all unknowns comparable (order 1 together) for SVDs and condition numbers.
    """
    return np.array([w0_rad_s if k.endswith("_rad_s") else 1.0 for k in keys])



def x0_tangent(x0: np.ndarray) -> np.ndarray:
    """Initial-state nuisance directions: small body rotations of the quaternion, then other states."""
    n_rest = x0.size - 4
    J = np.zeros((x0.size, 3 + n_rest))
    J[:4, :3] = quat_left_jacobian(x0[:4])
    J[4:, 3:] = np.eye(n_rest)
    return J


def retract(x0: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Apply a nuisance step: ``q <- normalise((1, d/2) (x) q)``, other states additively."""
    x = x0.copy()
    x[:4] = quat_retract(x0[:4], d[:3])
    x[4:] += d[3:]
    return x


def periodic_regressors(grid: Grid, spec: EstimationSpec) -> tuple[np.ndarray | None, list[str]]:
    per = spec.noise.periodic
    if per is None:
        return None, []
    u = per.harmonic * spec.loop.w0_rad_s * grid.t_s
    reg = np.zeros((grid.t_s.size, 2, 4))
    reg[:, 0, 0], reg[:, 0, 1] = np.cos(u), np.sin(u)
    reg[:, 1, 2], reg[:, 1, 3] = np.cos(u), np.sin(u)
    return reg, ["roll_cos_rad", "roll_sin_rad", "pitch_cos_rad", "pitch_sin_rad"]


@dataclass
class Problem:
    """An estimation problem: grid, noise, model functions and the parameter set."""

    spec: EstimationSpec
    grid: Grid
    keys: tuple[str, ...]
    noise: kalman.FilterNoise
    weights_known: bool
    base_params: np.ndarray
    periodic: np.ndarray | None
    periodic_keys: list[str] = field(default_factory=list)
    #: Nodes where the loop state is free again (first node of every stop after the first, slews
    #: not modelled; see :func:`reset_problem`); empty when the slews are modelled.
    reset_nodes: tuple[int, ...] = ()
    #: 1-sigma Gaussian prior of each nuisance parameter (the keys before the five combinations: gyro scale
    #: factors, the loop's gain and inverse time constant), in their units
    prior_sigma: tuple[float, ...] = ()

    @property
    def columns(self) -> tuple[str, ...]:
        """The model parameters of the Jacobians (:func:`jacobian_columns`)."""
        return jacobian_columns(self.keys, self.spec.loop.stabilisation)

    @property
    def fns(self):
        return sample_functions(self.spec.loop.stabilisation, self.grid.n_sub, self.columns,
                                self.spec.loop.onboard_kinematics)

    @property
    def T(self) -> np.ndarray:
        """``(n_columns, n_keys)``: the Jacobian columns each estimated parameter moves (:func:`param_map`)."""
        return param_map(self.keys, self.spec.loop.stabilisation, self.columns)

    @property
    def drift_cols(self) -> list[int]:
        return [self.columns.index(d) for d in _DRIFTS]

    def params_with(self, theta_par: np.ndarray) -> np.ndarray:
        """Model parameters at ``theta_par``: one vector, or one per node when the gains change by stop."""
        p = self.base_params.copy()
        p[..., [PARAM_INDEX[c] for c in self.columns]] += self.T @ theta_par
        return p

    def trajectory(self, theta_par: np.ndarray, starts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Reference states ``(N+1, nx)`` and signals ``(N, 2)``, restarted at every reset node (computed in chunks
        of :data:`kalman.CHUNK_NODES` nodes: the program input of one chunk at a time)."""
        g = self.grid
        n = g.t_s.size
        p = self.params_with(theta_par)
        fns = self.fns
        x = np.empty((n + 1, fns.nx))
        h0 = np.empty((n, 2))
        xc = None
        for s, c, d, restart in trajectory_chunks(self.reset_nodes, n):
            xc = starts[s] if restart else xc
            pp = p[c:d] if p.ndim == 2 else p
            xs, hs = reference_trajectory(fns, xc, pp, g.program_input(c, d), g.y[c:d], g.channels[c:d], g.h_s)
            x[c:d + 1], h0[c:d] = xs, hs  # x[d] is overwritten by the next segment's start at a reset
            xc = xs[-1]
        return x, h0

    def residuals(self, theta_par: np.ndarray, starts: list[np.ndarray], step: np.ndarray) -> np.ndarray | None:
        """Whitened residuals ``(n_rec, 2)`` of the rows linearised at ``(theta_par, starts)`` after ``step`` (the
        unknowns of :meth:`rows`), the rows made again chunk by chunk; None without the streamed filter."""
        g = self.grid
        p = self.params_with(theta_par)
        resets = tuple((j, x0_tangent(x0)) for j, x0 in zip(self.reset_nodes, starts[1:]))
        return kalman.innovation_rows_streamed(self.fns, g, None, p, None, self.T, x0_tangent(starts[0]),
                                               self.periodic, self.noise, resets=resets, drift_cols=self.drift_cols,
                                               residuals_of=step, starts=list(starts))

    def rows(self, theta_par: np.ndarray, starts: np.ndarray | list[np.ndarray], reduce: bool = False,
             keep_rows: bool = True, reference: tuple[np.ndarray, np.ndarray] | None = None):
        """Reference trajectory at ``(theta_par, starts)`` and the whitened innovation rows about it.

        ``starts``: the loop state at the first node and at every reset node (a single state
        array when there are no resets). Returns ``(w_e0, w_E, S)`` (:func:`kalman.innovation_rows`; ``S`` is
        None from the streamed filter, which does not keep it); with ``reduce`` what
        :func:`~calibopt.estimation.linear_solve.solve_step` takes: a
        :class:`~calibopt.estimation.linear_solve.ReducedRows` (the streamed filter) or ``(w_e0, w_E)``.
        ``reference``: the trajectory ``(x, h0)`` at that point (:meth:`trajectory`), made already (several fits'
        at once: :mod:`calibopt.estimation.lockstep`); None: made here, in the same pass as its Jacobians."""
        g = self.grid
        starts = [starts] if isinstance(starts, np.ndarray) and starts.ndim == 1 else list(starts)
        p = self.params_with(theta_par)
        resets = tuple((j, x0_tangent(x0)) for j, x0 in zip(self.reset_nodes, starts[1:]))
        fns, T, t0 = self.fns, self.T, x0_tangent(starts[0])
        # the reference trajectory is made in the same pass as its Jacobians, unless it is given
        x_ref, e0_ref = None, None
        if reference is not None:
            x_ref, e0_ref = reference[0], (g.y - reference[1])[g.rec]
        out = kalman.innovation_rows_streamed(fns, g, x_ref, p, e0_ref, T, t0, self.periodic, self.noise,
                                              resets=resets, drift_cols=self.drift_cols, reduce=reduce,
                                              keep_rows=keep_rows, starts=starts)
        if out is not None:
            return out[0] if reduce else out
        x, h0 = reference if reference is not None else self.trajectory(theta_par, starts)
        e0 = (g.y - h0)[g.rec]  # a missing reading's innovation: zeroed by innovation_rows (channels)
        dims = kalman.FilterDims.of(t0, len(resets), self.periodic, T.shape[1], self.noise)
        kalman.check_reference_size(g.t_s.size, dims, len(resets))
        jac = jacobians_along(fns, x, p, g.U, g.y, g.channels, g.h_s)
        out = kalman.innovation_rows(jac, g.rec, e0, T, t0, self.periodic, self.noise, resets=resets,
                                     drift_cols=self.drift_cols, channels=g.channels)
        return out[:2] if reduce else out


def trajectory_chunks(reset_nodes: tuple[int, ...], n: int) -> Iterator[tuple[int, int, int, bool]]:
    """``(segment, first, end, restart)`` of a trajectory pass over ``n`` nodes: a segment from the start and from
    every reset node (``restart``: the chunk that begins it, where the loop starts from the segment's start), each
    made :data:`kalman.CHUNK_NODES` nodes at a time (the program input of one chunk at a time)."""
    bounds = (0, *reset_nodes, n)
    for s, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        for c in range(a, b, kalman.CHUNK_NODES):
            yield s, c, min(c + kalman.CHUNK_NODES, b), c == a


def check_stops(tel: Telemetry) -> None:
    """The telemetry must contain stops of at least :data:`MIN_STOP_SAMPLES` samples."""
    segs = tel.stop_segments()
    if not segs:
        raise TelemetryError("no yaw stop found in psi_p (a stop is >= 2 consecutive samples at the same yaw); "
                             "the telemetry must contain the stops of the calibration maneuver")
    for first, last in segs:
        if last - first < MIN_STOP_SAMPLES:
            raise TelemetryError(
                f"stop at yaw {yaw_deg_text(np.rad2deg(tel.psi_p_rad[first]))} deg (t = {tel.t_s[first]:g} s) has "
                f"{last - first} samples; least squares needs at least {MIN_STOP_SAMPLES} per stop "
                "(record the whole stop)")


def make_problem(tel: Telemetry, spec: EstimationSpec, keys: tuple[str, ...] = COMBO_KEYS) -> Problem:
    """Check the telemetry for least squares and set up the grid and noise statistics."""
    check_stops(tel)
    grid = problem_grid(tel, spec)
    weights_known = spec.noise_known
    if weights_known:
        noise = kalman.FilterNoise.from_model(spec.noise, grid.sample_period_s, grid.h_s, white_floor_rad=1e-9)
    else:
        noise = kalman.FilterNoise(UNIT_SIGMA_RAD, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
    base = base_params(tel, grid, spec)
    periodic, pkeys = periodic_regressors(grid, spec)
    return Problem(spec, grid, keys, noise, weights_known, base, periodic, pkeys,
                   prior_sigma=nuisance_prior_sigma(leading_nuisance(keys), spec))


def problem_grid(tel: Telemetry, spec: EstimationSpec) -> Grid:
    """The estimator's grid of ``tel``: the loop's sample period (``noise.ehs_sample_period_s``, else found from the
    rows), RK4 steps of at most ``dt_s``, the declared orbit's rates, the commanded slew rate."""
    ts = spec.noise.ehs_sample_period_s if spec.noise.ehs_sample_period_s is not None else sample_period_from(tel)
    return build_grid(tel, ts, spec.dt_s, spec.loop.orbit_rates, spec.slew_rate_rad_s, spec.slew_acceleration_rad_s2)


#: The on-board calibration corrections of the parameter vector (zero in the estimator's model of a record).
_CORRECTIONS = ("corr_ehs_roll_rad", "corr_ehs_pitch_rad", "corr_gyro_drift_x_rad_s", "corr_gyro_drift_y_rad_s",
                "corr_gyro_drift_z_rad_s")


def base_params(tel: Telemetry, grid: Grid, spec: EstimationSpec) -> np.ndarray:
    """The model's parameters with every instrument error and on-board correction zero (the unknowns start from
    zero; the spec's errors are not known here): one vector, or one per node with its stop's gains."""
    base = np.array(spec.loop.params())
    base[: len(ERROR_NAMES)] = 0.0
    for k in _CORRECTIONS:
        base[PARAM_INDEX[k]] = 0.0
    return per_node_gains(base, tel, grid, spec) if spec.stop_gains is not None else base


def leading_nuisance(keys: tuple[str, ...]) -> tuple[str, ...]:
    """The nuisance keys that lead ``keys`` (they come before the parameters of interest)."""
    n = 0
    while n < len(keys) and (keys[n] in SCALE_FACTOR_KEYS or keys[n] in LOOP_PARAM_NAMES
                             or keys[n] in MISALIGNMENT_KEYS):
        n += 1
    return keys[:n]


def nuisance_keys(spec: EstimationSpec) -> tuple[str, ...]:
    """The nuisance parameters the options ask for, before the five combinations (each with a prior)."""
    opts = spec.options
    out = SCALE_FACTOR_KEYS if opts.scale_factor_prior is not None else ()
    if opts.fit_stabilisation:
        out += LOOP_PARAM_NAMES
    if opts.misalignment_prior_rad > 0:
        out = MISALIGNMENT_KEYS + out
    return out


def nuisance_prior_sigma(keys: tuple[str, ...], spec: EstimationSpec) -> tuple[float, ...]:
    """1-sigma priors of the nuisance ``keys``: the scale factors' spec; the loop's from the stabilisation spec.

    The loop is specified by natural frequency and damping (or tau and K); ``estimation.stabilisation_prior``
    is the relative 1 sigma of each. With ``K = wn / (2 zeta)`` and ``1/tau = 2 zeta wn`` (docs/physics.md) the
    relative errors of K and 1/tau are ``dwn/wn -+ dzeta/zeta``: independent, each ``sqrt(2)`` times that
    (for a loop given by tau and K, the relative 1 sigma of each directly).
    """
    opts, loop = spec.options, spec.loop
    out = []
    for k in keys:
        if k in SCALE_FACTOR_KEYS:
            sf = opts.scale_factor_prior
            out.append(float(sf[SCALE_FACTOR_KEYS.index(k)] if isinstance(sf, tuple) else sf))
        elif k in MISALIGNMENT_KEYS:
            out.append(opts.misalignment_prior_rad)
        elif k in LOOP_PARAM_NAMES:
            rel = opts.stabilisation_prior * (math.sqrt(2.0) if loop.stab_spec_second_order else 1.0)
            value = loop.stab_attitude_gain_1_s if k == "stab_gain_1_s" else 1.0 / loop.stab_time_constant_s
            out.append(rel * value)
        else:
            raise KeyError(f"no prior for nuisance parameter {k}")
    return tuple(out)


def per_node_gains(base: np.ndarray, tel: Telemetry, grid: Grid, spec: EstimationSpec) -> np.ndarray:
    """``(N, n_par)``: the parameters at every node, each with the gains of its stop (a slew flies the gains of
    the stop it leads to: a node after the last sample of stop ``i`` belongs to stop ``i + 1``)."""
    segs = tel.stop_segments()
    gains = spec.gains_of_stops(len(segs))
    ends = np.array([tel.t_s[last - 1] for _, last in segs[:-1]])
    idx = np.searchsorted(ends, grid.t_s, side="left")
    P = np.tile(base, (grid.t_s.size, 1))
    cols = [PARAM_INDEX[k] for k in ("k1_1_s", "k2_1_s", "k3_1_s")]
    for i, g in enumerate(gains):
        P[np.ix_(idx == i, cols)] = g.as_tuple()
    return P


def initial_guess(problem: Problem) -> np.ndarray:
    """Loop state at the first sample: attitude error from the first recorded signals."""
    g = problem.grid
    model = build_model(problem.spec.loop.stabilisation, problem.spec.loop.onboard_kinematics)
    eps, mu = g.y[int(np.flatnonzero(g.whole)[0])]  # the first node with both readings
    return initial_state(model, float(g.psi_rad[0]), (float(eps), 0.0, float(mu)))



def reset_problem(tel: Telemetry, spec: EstimationSpec, keys: tuple[str, ...] = COMBO_KEYS) -> Problem:
    """The problem with the slews not modelled: stops only, the loop state free at every stop's start.

    The telemetry is cut to the first stop's first sample and the last stop's last one;
    samples in slews are not used (missing nodes) and the loop state at the first node of
    every later stop is a new nuisance unknown (:func:`kalman.innovation_rows` ``resets``).
    What the slews do to the loop (body rotation about a tilted axis, gyro scale factors and
    misalignment times the slew rate, a program that is not what the telemetry's yaw column
    says between samples) then cannot bias the estimate; the price is the information the
    slews and the continuity of the state carry. The same problem with ``reset_nodes=()``
    carries the state through the slews by the model (their samples still unused): the
    hypothesis nested in it that :func:`likelihood_ratio` tests.
    """
    segs = tel.stop_segments()
    check_stops(tel)
    a, b = segs[0][0], segs[-1][1]
    cut = tel.rows(a, b)
    prob = make_problem(cut, spec, keys)
    g = prob.grid
    k = np.rint((cut.t_s - cut.t_s[0]) / g.sample_period_s).astype(np.int64)
    in_stop = np.zeros(g.t_s.size, dtype=bool)
    nodes = []
    for first, last in segs:
        lo, hi = int(k[first - a]), int(k[last - 1 - a])
        in_stop[lo:hi + 1] = True
        nodes.append(lo)
    prob.grid = replace(g, rec=g.rec & in_stop)
    prob.reset_nodes = tuple(j for j in nodes[1:] if j > 0)
    return prob

