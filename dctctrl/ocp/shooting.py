"""The shooting's pieces: the transcription, one phase's sensitivities, a shot and its sleeve-force peaks.

:class:`HybridShooting` is the transcription object (knots, span, CVODES tolerances);
:class:`_PhaseSensitivity` integrates one stage's ODE with its forward sensitivities in the
direction of every knot; :class:`_Shot` is what one shooting of the phases returns, with
the sleeve-force peaks of :func:`force_peaks`. :class:`dctctrl.ocp.problem.EngagementOCP`
shoots through the phases with them.

Units: SI throughout (Pa, s, rad/s, N); the NLP's knots are scaled by :data:`P_SCALE`.
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from dctctrl import metrics, profiles
from dctctrl.simulate import Result

#: Scale of the knot pressures in the NLP [Pa].
P_SCALE = 1e7


@dataclass(frozen=True)
class HybridShooting:
    """Shooting through the phases on CVODES, with exact forward sensitivities.

    Attributes
    ----------
    knots : int
        Knots of the piecewise-linear line pressure (the NLP's variables).
    span : float
        The knots cover ``span x`` the time bound; the last value is held after them.
    rtol, atol : float
        CVODES tolerances of the sensitivities (the events and states themselves come from
        the simulator at its own tolerances). At 1e-4 the gradient is within 0.11% of its
        value at 1e-8 and takes 0.35x the time (0.97 against 2.80 s at 20 knots); the
        trust region only needs the model to predict the direction of descent.
    """

    knots: int = 20
    span: float = 1.15
    rtol: float = 1e-4
    atol: float = 1e-6

    def times(self, horizon_s: float) -> np.ndarray:
        """Knot times [s] for a time bound ``horizon_s``."""
        return np.linspace(0.0, self.span * horizon_s, self.knots)


def _profile(times: np.ndarray, pressures: np.ndarray, source: str = "<optimum>") -> profiles.PiecewiseLinear:
    return profiles.piecewise_linear([float(t) for t in times], [float(p) for p in pressures], source=source)


class _PhaseSensitivity:
    """One stage's ODE on ``[t0, t0 + H]`` and its forward sensitivities in ``n`` directions.

    ``advance(x0, p, q, t0, H, dx0, dp, dq, dt0) -> (xf, dxf)``: the state after ``H``
    and its derivative for the seeds (state, stage parameter vector, profile values,
    start time), one column per direction; ``H`` is held fixed.
    """

    def __init__(self, stage, profile: profiles.Profile, throttle: float, n: int, rtol: float, atol: float):
        m = stage.model
        tau, t0, H = ca.SX.sym("tau"), ca.SX.sym("t0"), ca.SX.sym("H")
        q = ca.SX.sym("q", profile.n_values)
        u = ca.vertcat(*[{"throttle": throttle, "T_e": 0.0, "p_L": profile.expr(t0 + tau * H, q)}[k]
                         for k in m.input_names])
        ode = H * ca.substitute(m.xdot_expr, m.u_sym, u)
        par = ca.vertcat(m.p_sym, q, t0, H)
        F = ca.integrator(f"shoot_{stage.name}", "cvodes", {"x": m.x_sym, "p": par, "t": tau, "ode": ode}, 0.0, 1.0,
                          {"abstol": atol, "reltol": rtol, "max_num_steps": 100000})
        X0, P = ca.MX.sym("x0", m.nx), ca.MX.sym("p", par.shape[0])
        S0, SP = ca.MX.sym("dx0", m.nx, n), ca.MX.sym("dp", par.shape[0], n)
        xf = F(x0=X0, p=P)["xf"]
        dxf = ca.jtimes(xf, ca.vertcat(X0, P), ca.vertcat(S0, SP))
        self.F = ca.Function(f"sens_{stage.name}", [X0, P, S0, SP], [xf, dxf])
        self.nominal = ca.Function(f"nom_{stage.name}", [X0, P], [xf])
        self.np = m.p_sym.shape[0]


@contextlib.contextmanager
def _native_stderr_muted():
    """Silence what CVODES and CasADi write to file descriptor 2 when a sensitivity run fails (a dump of
    every input): the failure is retried or reported in one line instead."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


@dataclass
class _Shot:
    """One shooting of the phases for a knot vector: the lock-up time, clonk^2 per element and derivatives."""

    t_lock: float
    clonk_sq: np.ndarray  # (k,) [(rad/s)^2]
    sequence: list
    d_t_lock: np.ndarray | None = None  # (n,) [s per unit of scaled knot]
    d_clonk_sq: np.ndarray | None = None  # (k, n)
    z: np.ndarray | None = field(default=None, repr=False)  # [dx; dp; 1] of the Gramian at lock-up
    dz: np.ndarray | None = field(default=None, repr=False)  # (nz, n)
    result: Result | None = field(default=None, repr=False)  # the simulation, for the sensitivities
    forces: dict | None = None  # FORCE_WINDOWS name -> _Peak
    d_forces: dict | None = None  # FORCE_WINDOWS name -> (n,) [N per unit of scaled knot]


#: Windows of the sleeve-force bounds: name -> the stages whose span (:func:`dctctrl.metrics.stage_window`)
#: it covers; ``None``: the whole engagement, from the command to lock-up.
FORCE_WINDOWS = {"blocking": ("blocking",), "dog_indexing": ("dog_indexing",), "engagement": None}


@dataclass(frozen=True)
class _Peak:
    """The peak ``|F_axial|`` of one window: its value [N], the sign of ``F_axial`` there, its sample time [s]."""

    value_n: float
    sign: float
    t_s: float


def force_peaks(res: Result) -> dict:
    """The peak sleeve axial force of every :data:`FORCE_WINDOWS` window of ``res`` that took time.

    Peaks over the recorded samples, which include the states at every event, so the
    values are those :func:`dctctrl.measures.second_bump_ratio` divides.
    """
    t, F = res.t, np.asarray(res.signals["F_axial"])
    took_time = {s["name"] for s in res.stages if s["end_s"] > s["start_s"]}
    out = {}
    for name, stages in FORCE_WINDOWS.items():
        if stages is None:
            a, b = 0.0, res.lockup["t_s"]
        elif all(st in took_time for st in stages):
            a, b = metrics.stage_window(res.stages, *stages)
        else:
            continue
        idx = np.flatnonzero((t >= a) & (t <= b))
        i = idx[np.argmax(np.abs(F[idx]))]
        out[name] = _Peak(float(abs(F[i])), float(np.sign(F[i]) or 1.0), float(t[i]))
    return out


def _hat_weights(times: np.ndarray, t: float) -> np.ndarray:
    """d p_L(t) / d (knot pressures) of the piecewise-linear profile on ``times`` (last value held)."""
    w = np.zeros(times.size)
    if t >= times[-1]:
        w[-1] = 1.0
        return w
    i = int(np.searchsorted(times, t, side="right") - 1)
    a = (t - times[i]) / (times[i + 1] - times[i])
    w[i], w[i + 1] = 1.0 - a, a
    return w


def _slope(prof: profiles.Profile, t: float) -> float:
    """d p_L / dt at ``t`` [Pa/s] (right-hand slope at a knot, as the profile is right-continuous)."""
    times, ps = np.asarray(prof.times), np.asarray(prof.pressures)
    if t >= times[-1]:
        return 0.0
    i = int(np.searchsorted(times, t, side="right") - 1)
    return float((ps[i + 1] - ps[i]) / (times[i + 1] - times[i]))
