"""A stage integrated by the system's SUNDIALS CVODES from C, with no CasADi call per step.

CasADi's integrator times every function call it makes with a process-CPU clock,
a system call on a virtual machine (docs/simulation.md, section 12.2). Here the
stage's right-hand side and its sparse Jacobian are generated as C by CasADi and
compiled, with the loop of ``sundials_loop.c``, into one library linked against
SUNDIALS (CVODES, BDF with Newton iterations) and its KLU sparse direct solver;
Python calls it once per output grid. The energy quadratures are three more
states under the same error control, as in :class:`dctctrl.integrators.Cvodes`.

The stage loop stops at events itself (:meth:`_SundialsStage.until_event`): CVODES'
root finding locates the first guard crossing on its interpolant, so no step goes past
an event and no re-integration searches for it, and a stage's next chunk goes on from
where the last stopped instead of restarting CVODES at order 1.

Needs a C compiler and SUNDIALS 6 or later with KLU: on Debian or Ubuntu
``apt-get install libsundials-dev``. :func:`available` says whether they are there;
without them :class:`SundialsCvodes` raises :class:`~dctctrl.errors.SolverError`
when a simulator is built.
"""

from __future__ import annotations

import ctypes
import math
import time
from dataclasses import dataclass
from functools import lru_cache
from importlib.resources import files

import casadi as ca
import numpy as np

from dctctrl.errors import SolverError
from dctctrl.integrators import CFLAGS, StageODE, compiled_library, compiler, new_stats

#: Libraries the loop links against (Debian's libsundials-dev names them so).
LIBS = ("-lsundials_cvodes", "-lsundials_nvecserial", "-lsundials_sunmatrixsparse", "-lsundials_sunlinsolklu",
        "-lklu")
#: Where KLU's header is on Debian and Ubuntu.
INCLUDES = ("-I/usr/include/suitesparse",)
#: Counters ``dct_grid`` returns, in its order, as keys of :data:`dctctrl.integrators.STAT_KEYS`.
_COUNTERS = ("steps", "rhs_evals", "jac_evals", "lin_setups", "newton_iters", "error_test_fails")


def _loop_source() -> str:
    return files("dctctrl").joinpath("sundials_loop.c").read_text(encoding="utf-8")


@lru_cache(maxsize=1)
def available() -> str | None:
    """``None`` if the loop compiles and links here (a C compiler and SUNDIALS with KLU), else the reason."""
    x = ca.SX.sym("x", 2)
    t, p = ca.SX.sym("t"), ca.SX.sym("p", 1)
    try:
        _library(StageODE("probe", x, p, t, -p * x, ca.SX.zeros(0)))
    except SolverError as exc:
        return str(exc).splitlines()[0]
    return None


def _library(ode: StageODE) -> ctypes.CDLL:
    """The compiled library of ``ode`` (states and quadratures stacked) with the loop."""
    if compiler() is None:
        raise SolverError("no C compiler (set CC or install cc) for the SUNDIALS loop")
    n = ode.x.numel() + ode.quad.numel()
    y = ca.SX.sym("y", n)
    rhs = ca.substitute(ca.vertcat(ode.ode, ode.quad), ode.x, y[: ode.x.numel()])
    # the diagonal as structural entries: CVODES forms I - gamma J in the Jacobian's own storage
    J = ca.jacobian(rhs, y) + ca.SX(ca.Sparsity.diag(n), 0)
    if J.sparsity().nnz() < n or not all(J.sparsity().has_nz(i, i) for i in range(n)):
        raise SolverError(f"stage {ode.name}: the Jacobian lost its structural diagonal")
    guards = ca.SX(0, 1) if ode.guards is None else ca.substitute(ode.guards, ode.x, y[: ode.x.numel()])
    fns = [ca.Function("dct_rhs", [ode.t, y, ode.p], [rhs]), ca.Function("dct_jac", [ode.t, y, ode.p], [J]),
           ca.Function("dct_g", [ode.t, y, ode.p], [guards])]
    path = compiled_library(fns, flags=(*CFLAGS, *INCLUDES), extra_source=_loop_source(), libs=LIBS)
    lib = ctypes.CDLL(str(path))
    lib.dct_create.restype = ctypes.c_void_p
    lib.dct_create.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_double, ctypes.c_double,
                               ctypes.c_long]
    lib.dct_free.argtypes = [ctypes.c_void_p]
    dbl = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
    lib.dct_grid.argtypes = [ctypes.c_void_p, dbl, dbl, ctypes.c_int, ctypes.c_double, dbl,
                             np.ctypeslib.ndpointer(np.int64, flags="C_CONTIGUOUS"), ctypes.POINTER(ctypes.c_double)]
    ref = ctypes.POINTER(ctypes.c_int)
    lib.dct_run.argtypes = [ctypes.c_void_p, ctypes.c_int, dbl, dbl, ctypes.c_int, dbl, ctypes.c_double,
                            ctypes.c_double, dbl, dbl, np.ctypeslib.ndpointer(np.int64, flags="C_CONTIGUOUS"), dbl,
                            ref, ref]
    return lib


@dataclass(frozen=True)
class SundialsCvodes:
    """CVODES of the system's SUNDIALS, looping in C on compiled stage functions (module docstring).

    Tolerances of ``None`` take the simulator's options. The stage functions are always
    compiled (``compiled`` of ``build`` is accepted and ignored).
    """

    rtol: float | None = None
    atol: float | None = None
    max_num_steps: int = 200000

    def build(self, ode: StageODE, dt_out: float, chunk: int, rtol: float, atol: float, compiled: bool = False):
        return _SundialsStage(ode, dt_out, _library(ode), self.rtol or rtol, self.atol or atol, self.max_num_steps)


class _SundialsStage:
    def __init__(self, ode, dt_out, lib, rtol, atol, max_num_steps):
        self.name, self.dt_out, self.lib = ode.name, dt_out, lib
        self.nx, self.nq = ode.x.numel(), ode.quad.numel()
        self.np = ode.p.numel()
        self.ng = 0 if ode.guards is None else ode.guards.numel()
        #: whether :meth:`until_event` stops at the guards' zeros (the ODE came with guards)
        self.locates_events = self.ng > 0
        mem = lib.dct_create(self.nx + self.nq, self.np, self.ng, rtol, atol, max_num_steps)
        if not mem:
            raise SolverError(f"stage {ode.name}: SUNDIALS could not set up CVODES")
        self._mem = ctypes.c_void_p(mem)
        self._free = lib.dct_free
        self._y0 = np.zeros(self.nx + self.nq)
        self._counts = np.zeros(len(_COUNTERS), np.int64)
        self._t = ctypes.c_double(0.0)
        self._info, self._yroot = np.zeros(2), np.zeros(self.nx + self.nq)
        self._done, self._which = ctypes.c_int(0), ctypes.c_int(-1)
        # where the last until_event call ended, if the next may go on from there: (x, p, t, y, counters)
        self._end = None
        self.stats = new_stats()

    def __del__(self):
        mem, self._mem = getattr(self, "_mem", None), None
        if mem:
            self._free(mem)

    def reset(self):
        """Zero the counters in ``stats``."""
        self.stats = new_stats()

    def _run(self, x, p, nb, dt) -> np.ndarray:
        self._y0[: self.nx] = x
        self._y0[self.nx:] = 0.0
        out = np.empty((nb, self.nx + self.nq))
        t0 = time.perf_counter()
        flag = self.lib.dct_grid(self._mem, self._y0, np.ascontiguousarray(p, float), nb, dt, out, self._counts,
                                 ctypes.byref(self._t))
        self._account(t0, np.zeros(len(_COUNTERS), np.int64), flag, self._t.value, nb * dt)
        return out.T

    def _account(self, t0: float, counted, flag: int, reached: float, span: float) -> None:
        """Add a call's wall time since ``t0`` and its counters beyond ``counted`` to ``stats``; raise on ``flag``."""
        s = self.stats
        s["wall_s"] += time.perf_counter() - t0
        s["calls"] += 1
        for key, v, c in zip(_COUNTERS, self._counts, counted):
            s[key] += int(v - c)
        if flag != 0:
            raise SolverError(f"SUNDIALS CVODES failed in stage {self.name} (flag {flag}) at {reached:.9g} s "
                              f"into a call of {span:.3g} s")

    def until_event(self, x, p, times, eps: float = 1e-12, at_break: bool = False):
        """States and quadratures at ``times`` [s from the call's start], up to the first event.

        Parameters
        ----------
        x, p : the state at the call's start and the parameters (the start time last)
        times : (nb,) increasing output times from the start [s]
        eps : the event state is the interpolant's at the zero plus ``eps`` [s] (past it)
        at_break : the last of ``times`` is a profile breakpoint: no step goes past it (none
            reads the next segment), and the next call starts anew

        The call goes on from the last one's end if it starts there (the same state,
        parameters and time, and that call ended neither at an event nor at a breakpoint);
        else CVODES starts anew.

        Returns
        -------
        X, Q : (nx, k) and (3, k) arrays
            The first ``k`` samples (all of them when no guard fired); quadratures [J]
            from the call's start.
        event : tuple or None
            ``(h, x_event, q_event, guard)``: the event's time [s from the start], the state
            and quadratures there, and the index of the guard that decreased through zero.
        """
        times = np.ascontiguousarray(times, float)
        end = self._end
        go_on = (end is not None and np.array_equal(x, end[0]) and np.array_equal(p[:-1], end[1])
                 and abs(p[-1] - end[2]) <= 1e-12)
        if go_on:
            q0, counted = end[3], end[4]
        else:
            self._y0[: self.nx] = x
            self._y0[self.nx:] = 0.0
            q0, counted = np.zeros(self.nq), np.zeros(len(_COUNTERS), np.int64)
        self._end = None
        out = np.empty((times.size, self.nx + self.nq))
        t0 = time.perf_counter()
        t_break = p[-1] + times[-1] if at_break else math.nan
        flag = self.lib.dct_run(self._mem, int(not go_on), self._y0, np.ascontiguousarray(p, float), times.size,
                                times, eps, t_break, out, self._yroot, self._counts, self._info,
                                ctypes.byref(self._done), ctypes.byref(self._which))
        self._account(t0, counted, flag, self._info[0], times[-1])
        k, which = self._done.value, self._which.value
        Y = out[:k].T
        X, Q = Y[: self.nx].copy(), Y[self.nx:] - q0[:, None]
        if which < 0 and not at_break:
            self._end = (X[:, -1], np.array(p[:-1], float), p[-1] + times[-1], Y[self.nx:, -1].copy(),
                         self._counts.copy())
        if which < 0:
            return X, Q, None
        return X, Q, (float(self._info[1]), self._yroot[: self.nx].copy(), self._yroot[self.nx:] - q0, which)

    def grid(self, x, p, nb):
        self._end = None  # dct_grid restarts CVODES: until_event cannot go on from its own last end
        Y = self._run(x, p, nb, self.dt_out)
        return Y[: self.nx].copy(), Y[self.nx:].copy()

    def advance(self, x, p, h):
        self._end = None
        Y = self._run(x, p, 1, h)
        return Y[: self.nx, 0].copy(), Y[self.nx:, 0].copy()
