"""The IPOPT problem of a design with ``n`` stops (CasADi ``nlpsol``): the smooth criteria (their expectation over
a robust design's models), the Cholesky-slack forms of E and modified E, the epigraph of the entry and exit
slews."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from calibopt.choices import Criterion, RobustMode
from calibopt.design.problem import SLEW_ROBUST_MODEL_BOUND, DesignProblem
from calibopt.design.scenarios import NOMINAL, Scenario
from calibopt.units import ARCSEC


def _nlp_models(problem: DesignProblem) -> list[tuple[Scenario, float]]:
    """The distinct design models of the problem's scenarios with their summed weights. The design model sees a
    scenario's noise and scale-factor prior (its loop is the ideal one), so scenarios differing only in the loop
    share one. For the worst case one model is the worst, exactly: the largest noise multiplier with the largest
    scale-factor prior. Every noise sigma times ``k`` scales the information by ``1 / k^2`` (all covariances of the
    linear Gaussian model scale by ``k^2``), a wider prior on the nuisance scale factors leaves the combinations
    less information (Loewner order), and each criterion increases as the information decreases."""
    merged: dict[tuple[float, float], float] = {}
    for sc in problem.scenarios:
        sf = sc.scale_factor_sigma(problem.scale_factor_prior)
        merged[(sc.noise_scale, sf)] = merged.get((sc.noise_scale, sf), 0.0) + sc.weight
    if problem.robust_mode is RobustMode.WORST:
        merged = {(max(k for k, _ in merged), max(sf for _, sf in merged)): 1.0}
    return [(Scenario(noise_scale=k, scale_factor_prior=sf), w) for (k, sf), w in merged.items()]


def _nlp(problem: DesignProblem, n: int, gains_free: bool):
    """IPOPT problem for ``n`` stops; variables ``(psi[n], dwell[n] / T_max, gains[3], entry / T_max, exit / T_max)``
    and parameters ``(a_in, a_out)``: the start and end yaws on the turn nearest the first and last stops.

    The entry and exit slews are ``|psi_1 - a_in| / rate`` and ``|psi_n - a_out| / rate`` as epigraph variables
    (``e >= +-(psi - a) / rate``; the budget pushes them down onto the absolute value), so the NLP stays smooth."""
    T = problem.t_max_s
    x = ca.MX.sym("x", 2 * n + 5)
    par = ca.MX.sym("p", 2)
    psi, frac, g, e_io = x[:n], x[n:2 * n], x[2 * n:2 * n + 3], x[2 * n + 3:]
    nat = ca.DM([1.0, 1.0, problem.w0_rad_s, problem.w0_rad_s, problem.w0_rad_s])
    extra_x, extra_g, extra_lb, extra_ub = [], [], [], []
    crit = problem.criterion
    smooth = crit in (Criterion.EXPECTED_ERROR, Criterion.A, Criterion.D)
    models = _nlp_models(problem) if smooth else [(NOMINAL, 1.0)]
    fs = []
    # one raw information for all the models where they differ in the noise and the scale-factor prior only
    for info in problem.model_informations(n, gains_free, [sc for sc, _ in models], (psi, frac * T, g, e_io[0] * T)):
        info = info + 1e-10 * ca.trace(info) / 5 * ca.DM.eye(5)  # keeps an unidentifiable start finite
        if smooth:
            fs.append(_smooth_criterion(info, crit, problem, nat))
    if smooth:  # the expectation over the models (the worst case is one model, _nlp_models)
        f = sum(w * fk for (_, w), fk in zip(models, fs))
    else:
        # E / modified E through Cholesky slacks: Fn - t I = L1 L1^T (and s I - Fn = L2 L2^T), with
        # Fn the natural-unit information divided by a fixed constant (that of the equally spaced start)
        fn = info * (nat @ nat.T) / _e_norm(problem, n, gains_free)
        t = ca.MX.sym("t")
        l1 = ca.MX.sym("l1", 15)
        L1 = ca.tril(_unpack(l1))
        extra_x += [t, l1]
        extra_g.append(_lower(fn - t * ca.DM.eye(5) - L1 @ L1.T))
        extra_lb += [0.0] * 15
        extra_ub += [0.0] * 15
        if crit is Criterion.E:
            f = -t
        else:
            s_ = ca.MX.sym("s")
            l2 = ca.MX.sym("l2", 15)
            L2 = ca.tril(_unpack(l2))
            extra_x += [s_, l2]
            extra_g.append(_lower(s_ * ca.DM.eye(5) - fn - L2 @ L2.T))
            extra_lb += [0.0] * 15
            extra_ub += [0.0] * 15
            f = s_ / t
    rate = problem.slew_rate_rad_s
    # an acceleration limit adds rate / accel to every slew of a trapezoid profile (and less to a triangle's: the
    # budget is then conservative; the design as flown is fitted into it exactly, maneuvers.finalise)
    n_slews = (n - 1) + sum(y is not None for y in (problem.start_yaw_rad, problem.end_yaw_rad))
    profile_s = n_slews * rate / problem.slew_acceleration_rad_s2 if problem.slew_acceleration_rad_s2 else 0.0
    # the yaws increase (or, problem.descending, decrease): each slew's sweep and the whole sweep are positive
    sweep = psi[0] - psi[-1] if problem.descending else psi[-1] - psi[0]
    steps = psi[:-1] - psi[1:] if problem.descending else psi[1:] - psi[:-1]
    cons = ([steps] if n > 1 else []) + [sweep, ca.sum1(frac) * T + sweep / rate + ca.sum1(e_io) * T + profile_s]
    lb = [0.0] * (n - 1) + [0.0, 0.0]
    # a gap over 180 deg would be flown the short way; with keep_out_slews the slews turn along the allowed sector
    ub = [2 * math.pi if problem.keep_out_slews else math.pi] * (n - 1) + [2 * math.pi, T]
    for j, (given, end) in enumerate(((problem.start_yaw_rad, psi[0]), (problem.end_yaw_rad, psi[-1]))):
        if given is not None:  # e_j T rate >= |end - a_j|
            cons += [e_io[j] * T * rate - (end - par[j]), e_io[j] * T * rate + (end - par[j])]
            lb += [0.0, 0.0]
            ub += [ca.inf, ca.inf]
    if problem.slew_robust:
        # stops alone (the estimator's fallback when the telemetry rejects the slew model): per-axis expected
        # error no worse than the four-position maneuver's, as ratios of order 1
        # in angle-equivalent units (rates times 1/w0) with a small ridge: merged stops stay finite
        fn_s = problem.stops_fn(n)(psi, frac * T, e_io[0] * T) * (nat @ nat.T)
        fn_s = fn_s + 1e-9 * ca.trace(fn_s) / 5 * ca.DM.eye(5)
        Sn = ca.DM(problem.S) * ca.repmat(nat.T, 3, 1)  # S F^-1 S^T = (S N) Fn^-1 (S N)^T, Fn = N F N
        v = ca.diag(Sn @ ca.solve(fn_s, Sn.T))
        cons.append(v / ca.DM(problem.stops_reference))
        lb += [0.0] * 3
        ub += [SLEW_ROBUST_MODEL_BOUND] * 3
    if gains_free:
        wn = ca.sqrt(problem.w0_rad_s * (problem.w0_rad_s + g[1]))
        cons += [g[0] / (2 * wn), g[2] / (2 * wn)]
        lb += [problem.zeta_min] * 2
        ub += [ca.inf] * 2
    xx = ca.vertcat(x, *extra_x)
    gg = ca.vertcat(*cons, *extra_g)
    nlp = {"x": xx, "f": f, "g": gg, "p": par}
    # the slack forms (E, modified E) take more iterations than a smooth criterion, and so
    # do data gaps (a stop's information changes fast where its end crosses a gap's rounded edge)
    max_iter = problem.max_iter * (3 if extra_x else 1)
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.max_iter": max_iter,
            "ipopt.hessian_approximation": "limited-memory", "ipopt.tol": 1e-8,
            "ipopt.bound_relax_factor": 0.0,
            # the constraints' Jacobian by reverse sweeps: its nonlinear rows are few (the slew-robust bound's three)
            # against twice the stops' columns, so forward sweeps cost 3.4x as much (8.1 against 2.4 ms, 6 stops)
            "oracle_options": {"ad_weight": 1.0}}
    solver = FixedEliminated(f"co_design_{n}", nlp, opts)
    parts = ca.Function(f"co_design_parts_{n}", [x], [ca.vertcat(*fs) if fs else ca.MX(0)])
    return solver, np.array(lb + extra_lb), np.array([float(u) for u in ub] + extra_ub), len(extra_x), parts


class FixedEliminated:
    """An IPOPT solver of ``nlp`` called as ``ca.nlpsol``'s (``x0, lbx, ubx, lbg, ubg, p`` in the whole ``x``) whose
    fixed variables (``lbx == ubx``: the gains where they are not designed, an entry or exit slew there is not, a
    re-plan's first stop) are parameters, not variables.

    IPOPT takes a fixed variable out of its problem (``fixed_variable_treatment = make_parameter``), so its iterates
    are those of the problem without it; but through CasADi it asked for the objective's gradient twice per
    iteration (measured: ``2 (iterations + 2)`` calls against ``iterations + 2`` with none fixed), and the gradient
    is the NLP's costliest function. One solver per set of fixed variables, made at its first use."""

    def __init__(self, name: str, nlp: dict, opts: dict):
        self.name, self.opts = name, opts
        self.nlp = nlp
        self._solvers: dict[tuple[int, ...], ca.Function] = {}
        self._last: ca.Function | None = None

    def _solver(self, fixed: tuple[int, ...]) -> ca.Function:
        if fixed not in self._solvers:
            nx = self.nlp["x"].shape[0]
            free = [i for i in range(nx) if i not in set(fixed)]
            xf = ca.MX.sym("x", len(free))
            pf = ca.MX.sym("x_fixed", len(fixed))
            parts: list = [None] * nx
            for k, i in enumerate(free):
                parts[i] = xf[k]
            for k, i in enumerate(fixed):
                parts[i] = pf[k]
            # the same graph with the variable replaced (not a call of it: its derivatives then come by another way)
            f, g = ca.substitute([self.nlp["f"], self.nlp["g"]], [self.nlp["x"]], [ca.vertcat(*parts)])
            self._solvers[fixed] = ca.nlpsol(self.name, "ipopt",
                                             {"x": xf, "p": ca.vertcat(self.nlp["p"], pf), "f": f, "g": g}, self.opts)
        return self._solvers[fixed]

    def __call__(self, x0, lbx, ubx, lbg, ubg, p) -> dict[str, np.ndarray]:
        x0, lbx, ubx = (np.asarray(v, dtype=float).ravel() for v in (x0, lbx, ubx))
        fixed = tuple(int(i) for i in np.flatnonzero(lbx == ubx))
        free = np.setdiff1d(np.arange(x0.size), fixed)
        solver = self._last = self._solver(fixed)
        sol = solver(x0=x0[free], lbx=lbx[free], ubx=ubx[free], lbg=lbg, ubg=ubg,
                     p=np.concatenate([np.asarray(p, dtype=float).ravel(), lbx[list(fixed)]]))
        x = lbx.copy()
        x[free] = np.array(sol["x"]).ravel()
        return {"x": x}

    def stats(self) -> dict:
        """The last solve's IPOPT statistics (``ca.Function.stats``)."""
        return self._last.stats()


def _smooth_criterion(info, crit: Criterion, problem: DesignProblem, nat):
    """Expected error [arcsec^2], A or D of a symbolic information matrix."""
    if crit is Criterion.EXPECTED_ERROR:
        S = ca.DM(problem.S)
        return ca.trace(ca.DM(problem.W) @ S @ ca.solve(info, S.T)) / ARCSEC**2
    fn = info * (nat @ nat.T)
    scale = ca.trace(fn) / 5
    fn = fn / scale  # normalised; the scale is added back
    if crit is Criterion.A:
        return ca.trace(ca.inv(fn)) / scale
    return -ca.log(ca.det(fn)) - 5 * ca.log(scale)


def _e_norm(problem: DesignProblem, n: int, gains_free: bool) -> float:
    """Mean eigenvalue (natural units) of the equally spaced, equal-dwell design of ``n`` stops."""
    psi = np.arange(n) * 2 * math.pi / n
    frac = np.full(n, max((problem.t_max_s - psi[-1] / problem.slew_rate_rad_s) / n, problem.min_dwell_s))
    info = np.array(problem.info_fn(n, gains_free)(psi, frac, problem.operational_gains, 0.0))
    nat = np.array([1, 1, problem.w0_rad_s, problem.w0_rad_s, problem.w0_rad_s])
    return float(np.trace(info * np.outer(nat, nat)) / 5)


def _unpack(v):
    L = ca.MX.zeros(5, 5)
    k = 0
    for i in range(5):
        for j in range(i + 1):
            L[i, j] = v[k]
            k += 1
    return L


def _lower(m):
    return ca.vertcat(*[m[i, j] for i in range(5) for j in range(i + 1)])


def _slack_start(problem, n, x0, gains_free):
    """Feasible starting slacks for the E / modified-E formulations."""
    psi, frac, g = x0[:n], x0[n:2 * n], x0[2 * n:2 * n + 3]
    info = np.array(problem.info_fn(n, gains_free)(psi, frac * problem.t_max_s, g, x0[2 * n + 3] * problem.t_max_s))
    nat = np.array([1, 1, problem.w0_rad_s, problem.w0_rad_s, problem.w0_rad_s])
    fn = info * np.outer(nat, nat) / _e_norm(problem, n, gains_free) + 1e-10 * np.eye(5)
    lam = np.linalg.eigvalsh(fn)
    t = 0.5 * lam[0]
    out = [t, _pack(np.linalg.cholesky(fn - t * np.eye(5)))]
    if problem.criterion is Criterion.MODIFIED_E:
        s = 2 * lam[-1]
        out += [s, _pack(np.linalg.cholesky(s * np.eye(5) - fn))]
    return np.concatenate([np.atleast_1d(v) for v in out])


def _pack(L):
    return np.array([L[i, j] for i in range(5) for j in range(i + 1)])
