"""The NLP solvers on the shooting: the trust-region Gauss-Newton SQP and IPOPT.

:func:`trust_region` (the default) minimises the Gauss-Newton model of the exact-penalty
merit within a box of the knots (:func:`_subproblem`, SLSQP) and accepts only steps the
simulator confirms; :func:`_ipopt` hands the same shooting to IPOPT through the CasADi
callbacks :class:`_ShootingCallback` and :class:`_ShootingJacobian`. Both work on an
:class:`dctctrl.ocp.problem.EngagementOCP`, which calls them from its ``solve``.

Units: SI (Pa, s, rad/s); the knots are scaled by :data:`dctctrl.ocp.shooting.P_SCALE`,
the trust-region radii are in those scaled units.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np
from scipy.optimize import minimize

from dctctrl.errors import SolverError
from dctctrl.ocp.objective import (CLONK_PENALTY, FORCE_PENALTY, FORCE_SCALE_N, TIME_PENALTY, Objective, _feasibility,
                                   _force_rows, _merit, _shot_merit)
from dctctrl.ocp.shooting import P_SCALE, _Shot

if TYPE_CHECKING:  # annotations only: the problem calls its solvers, not the other way round
    from dctctrl.ocp.problem import EngagementOCP

#: Trust-region radii in scaled knot units (P_SCALE = 10 MPa): start 0.5 MPa, largest 5 MPa; the solve
#: stops below 10 kPa, where the simulator's event location makes the merit rough.
RADIUS_START, RADIUS_MAX, RADIUS_MIN = 0.05, 0.5, 1e-3


@dataclass
class TrustRegionResult:
    """The outcome of :func:`trust_region`: the accepted knots and why it stopped."""

    P: np.ndarray
    iterations: int
    converged: bool
    status: str


def _subproblem(ocp: EngagementOCP, objective: Objective, shot: _Shot, P: np.ndarray, radius: float):
    """The trust-region step: minimise the Gauss-Newton model of the merit within the box ``|d| <= radius``.

    Variables ``[d, a, s, f]``: the knot step, an epigraph of the largest clonk^2, a
    penalty slack, and one slack per sleeve-force bound (its linearised excess in
    :data:`FORCE_SCALE_N`). SLSQP solves it (a small, dense QCQP with convex quadratic
    constraints; IPOPT stalls on it, measured). Returns the step and the model's merit of it.
    """
    n, k, pmax = ocp.n, shot.clonk_sq.size, ocp.p_max / P_SCALE
    rows = _force_rows(objective, shot)
    m = len(rows)
    C = np.array([c for c, _ in rows]) / FORCE_SCALE_N
    Gf = np.array([g for _, g in rows]).reshape(m, n) / FORCE_SCALE_N
    D = (np.eye(n, k=1) - np.eye(n))[:-1] * P_SCALE / np.diff(ocp.times)[:, None] / ocp.p_rate_max
    DP = D @ P
    kind = objective.kind

    def f(x):
        d, a, s = x[:n], x[n], x[n + 1]
        t = shot.t_lock + shot.d_t_lock @ d
        forces = FORCE_PENALTY * np.sum(x[n + 2:])
        if kind == "clonk":
            return a + TIME_PENALTY * s + forces
        if kind == "time":
            return 1e3 * t + CLONK_PENALTY * s + forces
        return math.sqrt(max(a, 1e-12)) + objective.weight * t + forces

    def f_x(x):
        g = np.zeros(n + 2 + m)
        g[n + 2:] = FORCE_PENALTY
        if kind == "clonk":
            g[n], g[n + 1] = 1.0, TIME_PENALTY
        elif kind == "time":
            g[:n], g[n + 1] = 1e3 * shot.d_t_lock, CLONK_PENALTY
        else:
            g[:n], g[n] = objective.weight * shot.d_t_lock, 0.5 / math.sqrt(max(x[n], 1e-12))
        return g

    def epigraph(x):
        return x[n] - ocp.model(shot, x[:n])[0]

    def epigraph_x(x):
        J = np.zeros((k, n + 2 + m))
        J[:, :n], J[:, n] = -ocp.model(shot, x[:n])[1], 1.0
        return J

    # f >= (excess + its derivative d) / FORCE_SCALE_N for each force bound
    Jf = np.hstack([-Gf, np.zeros((m, 2)), np.eye(m)])

    # the penalised bound as a linear (time) or epigraph (clonk) inequality on the slack
    A = np.zeros(n + 2 + m)
    if kind == "clonk":
        A[:n], A[n + 1] = -1e3 * shot.d_t_lock, 1.0
        b = 1e3 * (shot.t_lock - objective.max_time_s)  # s >= 1e3 (t + dt d - T)
    else:
        A[n], A[n + 1] = -1.0, 1.0
        b = -objective.max_clonk_rad_s ** 2 if kind == "time" else 0.0  # s >= a - C^2
    R = np.zeros((2 * (n - 1), n + 2 + m))
    R[:n - 1, :n], R[n - 1:, :n] = -D, D
    cons = [{"type": "ineq", "fun": epigraph, "jac": epigraph_x},
            {"type": "ineq", "fun": lambda x: R @ x + np.concatenate([1 - DP, 1 + DP]), "jac": lambda x: R}]
    if kind != "weighted":
        cons.append({"type": "ineq", "fun": lambda x: np.array([A @ x - b]), "jac": lambda x: A[None, :]})
    if m:
        cons.append({"type": "ineq", "fun": lambda x: Jf @ x - C, "jac": lambda x: Jf})
    bounds = ([(max(-radius, -Pi), min(radius, pmax - Pi)) for Pi in P]
              + [(0.0, None), (0.0, None if kind != "weighted" else 0.0)] + [(0.0, None)] * m)
    a0 = float(shot.clonk_sq.max())
    s0 = {"clonk": 1e3 * max(0.0, shot.t_lock - (objective.max_time_s or 0.0)),
          "time": max(0.0, a0 - (objective.max_clonk_rad_s or 0.0) ** 2)}.get(kind, 0.0)
    x0 = np.concatenate([np.zeros(n), [a0, s0], np.maximum(C, 0.0)])
    r = minimize(f, x0, jac=f_x, bounds=bounds, constraints=cons, method="SLSQP",
                 options={"maxiter": 200, "ftol": 1e-12})
    d = np.clip(r.x[:n], [lo for lo, _ in bounds[:n]], [hi for _, hi in bounds[:n]]) if np.all(np.isfinite(r.x)) \
        else np.zeros(n)
    clonk_sq, _, t_lock = ocp.model(shot, d)  # the model's merit of the step SLSQP returned, met or not
    return d, _merit(objective, float(clonk_sq.max()), t_lock, FORCE_SCALE_N * (C + Gf @ d))


def trust_region(ocp: EngagementOCP, objective: Objective, P0: np.ndarray, max_iter: int = 40, progress=None,
                 verbose: bool = False) -> TrustRegionResult:
    """A trust-region Gauss-Newton SQP on the shooting.

    Each iteration minimises the Gauss-Newton model of an exact-penalty merit (the
    clonk^2 as the Gramian's quadratic form of the linearised lock-up state, the
    engagement time linearised) within a box of the knots, then shoots the step: it is
    accepted only when the simulated merit falls by at least a tenth of the predicted
    fall, and the box grows or shrinks with that ratio (the classical rule). So every
    accepted iterate is a real engagement, better than the last; a step across a
    nonsmooth point of the NLP (a stage sequence that changes) is refused, not taken.

    Parameters
    ----------
    ocp : EngagementOCP
    objective : Objective
    P0 : (n,) ndarray
        The warm start, scaled knots (``P_SCALE``).
    max_iter : int
        Trust-region iterations (each one shooting; an accepted step adds its sensitivities).
    progress : callable, optional
        ``progress(iteration, shot)`` after every accepted step.
    verbose : bool
        One line per iteration on stderr.
    """
    P = np.clip(np.asarray(P0, float), 0.0, ocp.p_max / P_SCALE)
    forces = objective.force_bounds
    shot = ocp.shoot(P, forces=forces)
    phi, radius = _shot_merit(objective, shot), RADIUS_START
    status, converged = "maximum iterations", False
    for it in range(1, max_iter + 1):
        d, model = _subproblem(ocp, objective, shot, P, radius)
        predicted = phi - model
        if predicted <= 1e-6 * abs(phi):
            status, converged = "the model predicts no further descent", True
            break
        trial = np.clip(P + d, 0.0, ocp.p_max / P_SCALE)
        try:
            new = ocp.shoot(trial, derivatives=False)
            phi_new = _shot_merit(objective, new)
        except SolverError:  # a step that does not engage within t_max
            new, phi_new = None, math.inf
        ratio, step = (phi - phi_new) / predicted, float(np.max(np.abs(d)))
        if verbose:
            print(f"trust region {it}: merit {phi:.5g} -> {phi_new:.5g} (predicted {model:.5g}), "
                  f"ratio {ratio:.2f}, radius {radius * P_SCALE / 1e6:.3g} MPa", file=sys.stderr)
        if ratio > 0.1:
            try:
                shot = ocp.shoot(trial, forces=forces)
            except SolverError:  # no sensitivities there: refuse the step
                radius = 0.5 * step
                continue
            P, phi = trial, phi_new
            if progress:
                progress(it, shot)
            if ratio > 0.75 and step > 0.9 * radius:
                radius = min(2.0 * radius, RADIUS_MAX)
            elif ratio < 0.25:
                radius *= 0.5
        else:
            radius = 0.5 * step
        if radius < RADIUS_MIN:
            status, converged = f"trust region below {RADIUS_MIN * P_SCALE / 1e3:g} kPa", True
            break
    return TrustRegionResult(P, it, converged, status)


def _ipopt(ocp: EngagementOCP, objective: Objective, P0: np.ndarray, warm_shot: _Shot, max_iter: int = 40,
           progress=None, verbose: bool = False) -> tuple:
    """IPOPT with a limited-memory Hessian on the shooting, from the scaled knots ``P0`` (shot as ``warm_shot``).

    The NLP's variables are the knots and an epigraph of the largest clonk^2; the bound
    and the rate limit are its constraints. Returns ``(P, success, status, iterations,
    wall time [s])``: the best iterate that meets the bound (IPOPT may end on a worse one),
    IPOPT's verdict, and the wall time of IPOPT's solve.
    """
    cb = _ShootingCallback(ocp, progress, _feasibility(objective))
    cb.offer(P0, warm_shot)
    Pv = ca.MX.sym("P", ocp.n)
    y = cb(Pv)  # [t_lock, clonk^2 per element]
    k = warm_shot.clonk_sq.size
    c = ca.MX.sym("c")  # epigraph of max clonk^2 [(rad/s)^2]
    dtk = np.diff(ocp.times)
    rate = (Pv[1:] - Pv[:-1]) * P_SCALE / dtk / ocp.p_rate_max  # within [-1, 1]
    g = [y[1:] - c, rate]
    lbg = [np.full(k, -np.inf), -np.ones(ocp.n - 1)]
    ubg = [np.zeros(k), np.ones(ocp.n - 1)]
    T_SCALE = 1e-2
    if objective.kind == "clonk":
        f = c
        g.append((y[0] - objective.max_time_s) / T_SCALE)
        lbg.append([-np.inf]), ubg.append([0.0])
    elif objective.kind == "time":
        f = y[0] / T_SCALE
        g.append(c - objective.max_clonk_rad_s ** 2)
        lbg.append([-np.inf]), ubg.append([0.0])
    else:
        f = ca.sqrt(c + 1e-12) + objective.weight * y[0]
    opts = {"ipopt.max_iter": max_iter, "ipopt.tol": 1e-6, "ipopt.acceptable_tol": 1e-4,
            "ipopt.acceptable_iter": 5, "ipopt.hessian_approximation": "limited-memory",
            "ipopt.limited_memory_max_history": 20,
            "ipopt.print_level": 5 if verbose else 0, "print_time": False, "ipopt.sb": "yes",
            "ipopt.mu_strategy": "adaptive"}
    solver = ca.nlpsol("ocp", "ipopt", {"x": ca.vertcat(Pv, c), "f": f, "g": ca.vertcat(*g)}, opts)
    x0 = np.append(P0, max(warm_shot.clonk_sq.max(), 1e-8))
    lbx = np.append(np.zeros(ocp.n), 0.0)
    ubx = np.append(np.full(ocp.n, ocp.p_max / P_SCALE), np.inf)
    t0 = time.perf_counter()
    sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=np.concatenate([np.ravel(v) for v in lbg]),
                 ubg=np.concatenate([np.ravel(v) for v in ubg]))
    wall = time.perf_counter() - t0
    stats = solver.stats()
    Popt = np.clip(np.asarray(sol["x"]).ravel()[: ocp.n], 0.0, ocp.p_max / P_SCALE)
    shot = ocp.shoot(Popt, derivatives=False)
    cb.offer(Popt, shot)
    if cb.best is not None:  # the best iterate within the bound, which is IPOPT's own when it converged
        Popt = cb.best[1]
    return Popt, bool(stats["success"]), str(stats["return_status"]), int(stats.get("iter_count", 0)), wall


class _ShootingCallback(ca.Callback):
    """``P -> [lock-up time, clonk^2 per element]`` for IPOPT, with the shooting's exact Jacobian."""

    def __init__(self, ocp: EngagementOCP, progress=None, feasible=None):
        ca.Callback.__init__(self)
        self.ocp, self.progress, self.count = ocp, progress, 0
        # the best iterate that meets the bound: (cost, P), with ``feasible(shot) -> cost or None``
        self.feasible, self.best = feasible, None
        self.k = len(ocp.gramian.elements)  # the warm start's shooting built it
        self.construct("shoot", {"enable_fd": False})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.ocp.n, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1 + self.k, 1)

    def eval(self, arg):
        P = np.asarray(arg[0]).ravel()
        shot = self.ocp.shoot(P, derivatives=False)
        self.offer(P, shot)
        return [ca.DM(np.concatenate([[shot.t_lock], shot.clonk_sq]))]

    def offer(self, P, shot) -> None:
        """Keep ``P`` if it is the best iterate so far that meets the bound (IPOPT may end on a worse one)."""
        cost = self.feasible(shot) if self.feasible else None
        if cost is not None and (self.best is None or cost < self.best[0]):
            self.best = (cost, P.copy())

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac_cb = _ShootingJacobian(self, name, opts)
        return self._jac_cb


class _ShootingJacobian(ca.Callback):
    def __init__(self, parent: _ShootingCallback, name, opts):
        ca.Callback.__init__(self)
        self.parent = parent
        self.construct(name, opts)

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.parent.ocp.n, 1) if i == 0 else ca.Sparsity.dense(1 + self.parent.k, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1 + self.parent.k, self.parent.ocp.n)

    def eval(self, arg):
        shot = self.parent.ocp.shoot(np.asarray(arg[0]).ravel(), derivatives=True)
        self.parent.count += 1
        if self.parent.progress:
            self.parent.progress(self.parent.count, shot)
        return [ca.DM(np.vstack([shot.d_t_lock[None, :], shot.d_clonk_sq]))]
