"""Several fits on one grid in lockstep: their reference trajectories and Kalman filters run together, one fit per SIMD
lane.

The draws of a Monte Carlo fly the same program on the same sample grid with the same model; only their telemetry and
their estimates differ. Each Gauss-Newton pass starts with the reference trajectory at the current estimate
(:meth:`~calibopt.estimation.problem.Problem.trajectory`): a sequential recursion, so one fit cannot use the CPU's SIMD
lanes for it (the Jacobians along it are lane-wise over samples already, :mod:`~calibopt.estimation.sample_map`), and it
was the largest part of a realistic_leo fit (5.9 of 13.5 ms per pass). Fits in lockstep put one fit per lane: every
round, each fit runs until it needs its next trajectory (:class:`~calibopt.estimation.gauss_newton.TrajectoryRequest`),
the requests on the same grid are made in one lane-wise pass
(:func:`~calibopt.estimation.sample_lanes.reference_trajectories`), then their least-squares rows in one lane-wise
filter pass that makes each node's Jacobians in its own loop (:func:`rows_in_lanes`: each fit's rows bitwise its own
filter's), and each fit goes on with its own step. Where every request of a pass wants its rows, the filter makes the
trajectories itself (:func:`rows_with_trajectories`: each node's sample map gives the next node's state with its
Jacobians; the same states, bitwise, with no trajectory pass of their own). A fit that converges leaves the lockstep;
the others carry on. Every fit takes the iterations it takes alone: the same estimates to the rounding of the trajectory
(glibc's vector sin and cos: 1e-15 of a state; the estimates to 1e-11).
"""

from __future__ import annotations

from collections.abc import Generator, Sequence
from typing import Any

import numpy as np

from calibopt.errors import SolverError
from calibopt.estimation import kalman_lanes
from calibopt.estimation.gauss_newton import TrajectoryAnswer, TrajectoryRequest
from calibopt.estimation.problem import trajectory_chunks, x0_tangent
from calibopt.estimation.sample_lanes import lane_width, lanes_library, reference_trajectories

Steps = Generator[TrajectoryRequest, "TrajectoryAnswer | None", Any]


def grid_key(req: TrajectoryRequest) -> tuple:
    """What the trajectories of two requests must share to be made in one lane-wise pass: the compiled model, the
    nodes, the program input (yaw program, knots, orbit), the RK4 steps, the reset nodes and the parameters' form."""
    prob = req.prob
    g = prob.grid
    return (prob.fns.ref.name(), g.t_s.size, g.n_sub, g.h_s, g.sample_period_s, id(g.orbit_rates), prob.reset_nodes,
            prob.base_params.ndim, g.program_digest)


def trajectories(reqs: Sequence[TrajectoryRequest], lib) -> list[tuple[np.ndarray, np.ndarray]]:
    """The trajectories ``(x, h0)`` of ``reqs`` (at most :func:`lane_width`, one :func:`grid_key`) in one lane-wise
    pass, restarted at the reset nodes as :meth:`~calibopt.estimation.problem.Problem.trajectory` does."""
    prob0 = reqs[0].prob
    g = prob0.grid
    n = g.t_s.size
    nx = prob0.fns.nx
    P = np.array([r.prob.params_with(r.theta_all) for r in reqs])  # (L, n_par) or per node (L, N, n_par)
    Y = np.array([r.prob.grid.y for r in reqs])
    R = np.array([r.prob.grid.channels for r in reqs])
    x = np.empty((len(reqs), n + 1, nx))
    h0 = np.empty((len(reqs), n, 2))
    xc = None
    for s, c, d, restart in trajectory_chunks(prob0.reset_nodes, n):
        xc = np.array([r.starts[s] for r in reqs]) if restart else xc
        pp = P[:, c:d] if P.ndim == 3 else P
        xs, hs = reference_trajectories(lib, xc, pp, g.program_input(c, d), Y[:, c:d], R[:, c:d], g.h_s)
        x[:, c:d + 1], h0[:, c:d] = xs, hs  # x[:, d] is overwritten by the next segment's start at a reset
        xc = xs[:, -1]
    return [(x[i], h0[i]) for i in range(len(reqs))]


def rows_in_lanes(reqs: Sequence[TrajectoryRequest], refs: Sequence[tuple[np.ndarray, np.ndarray]]):
    """The folded least-squares rows of ``reqs`` (one :func:`grid_key`, each wanting its rows) along their
    trajectories ``refs``: :meth:`~calibopt.estimation.problem.Problem.rows` of each, with one lane-wise filter pass
    for all (:func:`~calibopt.estimation.kalman_lanes.innovation_rows_lanes`); None where that does not serve."""
    probs = [r.prob for r in reqs]
    p0 = probs[0]
    ps = [pr.params_with(r.theta_all) for pr, r in zip(probs, reqs)]
    resets = [tuple((j, x0_tangent(x0)) for j, x0 in zip(pr.reset_nodes, r.starts[1:])) for pr, r in zip(probs, reqs)]
    t0s = [x0_tangent(r.starts[0]) for r in reqs]
    e0s = [(pr.grid.y - h0)[pr.grid.rec] for pr, (_, h0) in zip(probs, refs)]
    return kalman_lanes.innovation_rows_lanes(p0.fns, [pr.grid for pr in probs], [x for x, _ in refs], ps, e0s,
                                              p0.T, t0s, p0.periodic, p0.noise, resets, p0.drift_cols,
                                              all(r.keep_rows for r in reqs))


def rows_with_trajectories(reqs: Sequence[TrajectoryRequest]):
    """:func:`trajectories` and :func:`rows_in_lanes` of ``reqs`` in one lane-wise filter pass: each node's sample map
    gives the next node's state with its Jacobians (:func:`~calibopt.estimation.kalman_lanes.innovation_rows_lanes`
    with the trajectories made in the pass), so no trajectory pass of its own. ``(x, h0, rows)`` per request, or None
    where that does not serve."""
    probs = [r.prob for r in reqs]
    p0 = probs[0]
    ps = [pr.params_with(r.theta_all) for pr, r in zip(probs, reqs)]
    resets = [tuple((j, x0_tangent(x0)) for j, x0 in zip(pr.reset_nodes, r.starts[1:])) for pr, r in zip(probs, reqs)]
    t0s = [x0_tangent(r.starts[0]) for r in reqs]
    return kalman_lanes.innovation_rows_lanes(p0.fns, [pr.grid for pr in probs], None, ps, None, p0.T, t0s,
                                              p0.periodic, p0.noise, resets, p0.drift_cols,
                                              all(r.keep_rows for r in reqs), starts_list=[r.starts for r in reqs])


def run_lockstep(steps: Sequence[Steps]) -> list[Any]:
    """Run the fits' generators (:func:`~calibopt.estimation.gauss_newton.gauss_newton_steps`,
    :func:`~calibopt.estimation.lsq.estimate_lsq_steps`) together; returns what each returns, or the exception it
    raised (an ``Exception``: the caller decides which are a failed fit). A request alone on its grid, or with no
    lane-wise model, is left to its fit's own pass."""
    out: list[Any] = [None] * len(steps)
    pending: dict[int, TrajectoryRequest] = {}

    def advance(i: int, answer) -> None:
        try:
            pending[i] = steps[i].send(answer)
        except StopIteration as stop:
            pending.pop(i, None)
            out[i] = stop.value
        except Exception as exc:  # noqa: BLE001 - handed to the caller, who knows which are a failed fit
            pending.pop(i, None)
            out[i] = exc

    for i in range(len(steps)):
        advance(i, None)
    width = lane_width()
    while pending:
        groups: dict[tuple, list[int]] = {}
        for i, req in pending.items():
            groups.setdefault(grid_key(req), []).append(i)
        answers: dict[int, Any] = {}
        for idx in groups.values():
            lib = lanes_library(pending[idx[0]].prob.fns) if len(idx) > 1 else None
            if lib is None:
                continue
            for i in idx[1:]:  # one program on one grid: its inputs made once for all
                pending[i].prob.grid.share_inputs(pending[idx[0]].prob.grid)
            for k in range(0, len(idx), width):
                part = idx[k:k + width]
                if len(part) < 2:
                    continue
                reqs = [pending[i] for i in part]
                try:
                    # the rows with the trajectories made in the same pass; else the trajectories, then their rows
                    made = rows_with_trajectories(reqs) if all(r.rows for r in reqs) else None
                    if made is None:
                        refs = trajectories(reqs, lib)
                        rows = rows_in_lanes(reqs, refs) if all(r.rows for r in reqs) else None
                        made = [(x, h0, None if rows is None else rows[i]) for i, (x, h0) in enumerate(refs)]
                except (SolverError, FloatingPointError):  # a lane went non-finite: each fit meets it alone
                    continue
                answers.update(zip(part, (TrajectoryAnswer(*m) for m in made)))
        for i in list(pending):
            advance(i, answers.get(i))
    return out
