"""Integration methods for one stage of the hybrid simulation, passed in as objects.

The simulator asks a method for two things: the state on an output grid
(``grid``) and the state after a given duration (``advance``, used to locate
events and profile breakpoints). Both return the quadratures of
``[input power, dissipation, stored power]`` as well.

* :class:`Cvodes` -- CasADi's CVODES (variable-order BDF, exact sparse Jacobian);
  the default.
* :class:`Scipy` -- any :func:`scipy.integrate.solve_ivp` method on the same
  right-hand side (the paper's MATLAB ``ode45`` is ``Scipy("RK45", max_step=1e-6,
  rtol=1e-4, atol=1e-7)``), for benchmarks and independent checks.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.integrate import solve_ivp

from dctctrl.errors import SolverError


@dataclass(frozen=True)
class StageODE:
    """A stage's ODE: ``xdot(x, p, t0 + t)`` and its power quadratures, all CasADi SX."""

    name: str
    x: ca.SX
    p: ca.SX  # model parameters and t0 (the chunk start time) last
    t: ca.SX
    ode: ca.SX
    quad: ca.SX


@dataclass(frozen=True)
class Cvodes:
    """CasADi CVODES. ``rtol``/``atol`` of ``None`` take the simulator's options."""

    rtol: float | None = None
    atol: float | None = None
    max_num_steps: int = 200000

    def build(self, ode: StageODE, dt_out: float, chunk: int, rtol: float, atol: float):
        return _CvodesStage(ode, dt_out, chunk, self.rtol or rtol, self.atol or atol, self.max_num_steps)


class _CvodesStage:
    def __init__(self, ode, dt_out, chunk, rtol, atol, max_num_steps):
        opts = dict(abstol=atol, reltol=rtol, max_num_steps=max_num_steps, quad_err_con=True)
        grid = dt_out * np.arange(1, chunk + 1)
        self.F = ca.integrator(f"F_{ode.name}", "cvodes", {"x": ode.x, "p": ode.p, "t": ode.t, "ode": ode.ode,
                                                          "quad": ode.quad}, 0.0, grid, opts)
        tau, h = ca.SX.sym("tau"), ca.SX.sym("h")
        scaled = {"x": ode.x, "p": ca.vertcat(ode.p, h), "t": tau,
                  "ode": h * ca.substitute(ode.ode, ode.t, h * tau), "quad": h * ca.substitute(ode.quad, ode.t, h * tau)}
        self.Fh = ca.integrator(f"Fh_{ode.name}", "cvodes", scaled, 0.0, 1.0, opts)

    def grid(self, x, p, nb):
        r = self.F(x0=x, p=p)
        return np.asarray(r["xf"])[:, :nb], np.asarray(r["qf"])[:, :nb]

    def advance(self, x, p, h):
        r = self.Fh(x0=x, p=np.concatenate([p, [h]]))
        return np.asarray(r["xf"]).ravel(), np.asarray(r["qf"]).ravel()


@dataclass(frozen=True)
class Scipy:
    """:func:`scipy.integrate.solve_ivp` with ``method`` on the same right-hand side.

    ``jacobian=True`` hands implicit methods (BDF, Radau, LSODA) the exact CasADi
    Jacobian. Tolerances of ``None`` take the simulator's options.
    """

    method: str = "RK45"
    max_step: float = np.inf
    rtol: float | None = None
    atol: float | None = None
    jacobian: bool = True

    def build(self, ode: StageODE, dt_out: float, chunk: int, rtol: float, atol: float):
        return _ScipyStage(ode, dt_out, chunk, self, self.rtol or rtol, self.atol or atol)


class _ScipyStage:
    def __init__(self, ode, dt_out, chunk, cfg: Scipy, rtol, atol):
        n = ode.x.numel()
        aug = ca.vertcat(ode.ode, ode.quad)
        xq = ca.SX.sym("xq", n + ode.quad.numel())
        rhs = ca.substitute(aug, ode.x, xq[:n])
        self.f = ca.Function(f"rhs_{ode.name}", [ode.t, xq, ode.p], [rhs])
        self.J = ca.Function(f"rhsjac_{ode.name}", [ode.t, xq, ode.p], [ca.jacobian(rhs, xq)])
        self.n, self.nq, self.dt, self.chunk = n, ode.quad.numel(), dt_out, chunk
        self.cfg, self.rtol, self.atol = cfg, rtol, atol

    def _solve(self, x, p, t_end, t_eval):
        y0 = np.concatenate([x, np.zeros(self.nq)])
        kw = {}
        if self.cfg.jacobian and self.cfg.method in ("BDF", "Radau", "LSODA"):
            kw["jac"] = lambda t, y: np.asarray(self.J(t, y, p))
        sol = solve_ivp(lambda t, y: np.asarray(self.f(t, y, p)).ravel(), (0.0, t_end), y0, method=self.cfg.method,
                        t_eval=t_eval, rtol=self.rtol, atol=self.atol, max_step=self.cfg.max_step, **kw)
        if not sol.success:
            raise SolverError(f"scipy {self.cfg.method} failed: {sol.message}")
        return sol.y

    def grid(self, x, p, nb):
        tg = self.dt * np.arange(1, nb + 1)
        Y = self._solve(x, p, tg[-1], tg)
        return Y[: self.n], Y[self.n:]

    def advance(self, x, p, h):
        Y = self._solve(x, p, h, np.array([h]))
        return Y[: self.n, -1], Y[self.n:, -1]
