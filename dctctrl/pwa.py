"""Exact propagation of a piecewise-affine system with dead-zone contacts.

After lock-up the driveline is affine between contact events: every lashed gear
mesh and dog spline is a dead-zone contact (:func:`dctctrl.components.base.contact_force`)
whose force, with deflection ``delta`` [m or rad], its rate ``v`` and half lash
``h``, is::

    F = max(k (delta - h) + c v, 0)    if delta >  h      (mode +1, flank +)
    F = min(k (delta + h) + c v, 0)    if delta < -h      (mode -1, flank -)
    F = 0                               otherwise          (mode  0, in the lash)

The clipped branches (a separating damped contact whose force would pull) are
force-free, so they belong to mode 0: a contact is in mode +1 exactly when both
``s+ = delta - h`` and ``F+ = k s+ + c v`` are positive, in mode -1 when both
``s- = delta + h`` and ``F- = k s- + c v`` are negative. All four are linear in
the state. In a contact mode ``m`` (one mode per contact) the system is
``dz/dt = M_m z`` with ``z = [x; 1]`` and ``M_m = [[A_m, b_m], [0, 0]]``.

:class:`Propagator` advances ``z`` on a uniform grid of step ``dt``, by a loop in C
(``pwa_loop.c``, the same algorithm step by step) where a C compiler is, else by the
Python methods below, which document it:

* per mode, ``Phi = expm(M_m dt)`` is computed once (:class:`_Mode`); the Python loop
  also forms its powers ``Phi^1 .. Phi^B``, so that a block of ``B`` grid steps inside
  one mode is one matrix product;
* a step ends its mode's validity if a contact's mode differs at its end, or if
  one of the linear functions above turns towards zero and back inside it (a
  possible crossing and return within the step, :meth:`Propagator._suspect`);
* such a step is examined on the exact solution: its Taylor series ``z(s) =
  sum_k (M s)^k z / k!`` (summed to rounding, :func:`taylor_terms`), sampled
  at :data:`FINE` points, and the first exit is located by Brent's method on it;
  the state at the event is the series at the root, and the rest of the step is
  propagated in the new mode.

Grazing: a contact function that only touches zero (a deflection that reaches
the lash edge with zero rate) does not change the mode. Where an exit is found at
a tangency, the new mode is kept only if the trajectory in it does not return at
once (its exit back, at the event and a thousandth of the remaining step later but
at least 100 event tolerances, is not both times at or below zero); otherwise the
old mode goes on, with the exit that touched zero armed again only once it is
positive. After an event, the new mode's exits that are not positive (rising
through zero) are armed likewise.
A graze thus changes no mode, and no contact chatters.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass, field
from functools import lru_cache
from importlib.resources import files

import numpy as np
from scipy.linalg import expm, matrix_balance
from scipy.optimize import brentq
from threadpoolctl import ThreadpoolController

from dctctrl.errors import SolverError
from dctctrl.integrators import compiled_library

#: Grid steps per cached block of transition-matrix powers.
BLOCK = 64
#: Points at which a suspect step's exact solution is sampled for its first exit.
FINE = 33
_THREADPOOLS = None


def single_threaded_blas():
    """A context in which BLAS uses one thread.

    The propagation multiplies small matrices (tens of rows): a threaded BLAS
    spends far more on waking and synchronising its threads than on the product
    (measured: ``expm`` of a 46 x 46 matrix 12 ms with the default threads on a
    2-core machine, 0.1-0.2 ms on one).
    """
    global _THREADPOOLS
    if _THREADPOOLS is None:
        _THREADPOOLS = ThreadpoolController()
    return _THREADPOOLS.limit(limits=1, user_api="blas")


#: A step is examined on its exact solution when a contact function's cubic interpolant comes
#: within this fraction of its swing of zero (far above the interpolant's error, far below one).
GRAZE_MARGIN = 1e-3
#: The shortest probe after an event, in event tolerances (:meth:`Propagator._probe_time`).
PROBE_EVENT_TOLS = 100
#: Mode changes (events and grazes) allowed within one grid step before the contacts are said to chatter.
MAX_SWITCHES = 200
#: Highest Taylor order of the in-step solution (the series is summed until its terms vanish).
MAX_ORDER = 60
#: The grid loops: ``"c"`` (``pwa_loop.c``, compiled), ``"python"``, ``"auto"`` (C where a compiler is).
KERNELS = ("auto", "c", "python")
#: Compiler flags of the C loop: optimised and vectorised, but no contraction into fused multiply-adds,
#: so that a machine's results do not depend on its instruction set.
C_LOOP_FLAGS = ("-O3", "-ffp-contract=off")


@dataclass(frozen=True)
class Contact:
    """A dead-zone contact on linear functions of ``z = [x; 1]``.

    Attributes
    ----------
    name : str
    d : (n + 1,) array
        ``delta = d @ z`` [m or rad] (the last entry holds any offset).
    v : (n + 1,) array
        ``d(delta)/dt = v @ z`` [m/s or rad/s].
    k : float
        Contact stiffness [N/m or N m/rad].
    c : float
        Contact damping [N s/m or N m s/rad], 0 allowed.
    half : float
        Half the total lash [m or rad], positive.
    """

    name: str
    d: np.ndarray
    v: np.ndarray
    k: float
    c: float
    half: float

    def rows(self) -> np.ndarray:
        """``(4, n + 1)``: the rows of ``s+, F+, s-, F-``."""
        e = np.zeros_like(self.d)
        e[-1] = self.half
        sp, sm = self.d - e, self.d + e
        return np.array([sp, self.k * sp + self.c * self.v, sm, self.k * sm + self.c * self.v])


def classify(L: np.ndarray) -> np.ndarray:
    """Contact modes (+1, 0, -1) from the contact functions ``L`` (rows ``s+, F+, s-, F-`` per contact).

    ``L`` is ``(4 nc, ...)``; the result ``(nc, ...)``.
    """
    L = L.reshape(-1, 4, *L.shape[1:])
    plus = (L[:, 0] > 0) & (L[:, 1] > 0)
    minus = (L[:, 2] < 0) & (L[:, 3] < 0)
    return plus.astype(int) - minus.astype(int)


def exit_values(L: np.ndarray, modes) -> np.ndarray:
    """The exit functions of ``modes``: positive inside the mode, at most zero once it is left.

    Two per contact: in mode +1 ``min(s+, F+)`` (twice), in mode -1 ``min(-s-, -F-)``
    (twice), in mode 0 ``max(-s+, -F+)`` (towards +1) and ``max(s-, F-)`` (towards -1).
    ``L`` is ``(4 nc, ...)``; the result ``(2 nc, ...)``.
    """
    rows, sign, is_min = _exit_layout(tuple(modes))
    A, B = sign[:, None] * L[rows[:, 0]].reshape(len(rows), -1), sign[:, None] * L[rows[:, 1]].reshape(len(rows), -1)
    out = np.where(is_min[:, None], np.minimum(A, B), np.maximum(A, B))
    return out.reshape(len(rows), *L.shape[1:])


@lru_cache(maxsize=4096)
def _exit_layout(modes: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per exit function of ``modes``: its two rows of the contact functions, their sign, min (or max)."""
    rows, sign, is_min = [], [], []
    for i, m in enumerate(modes):
        for which in (0, 1):
            upper = m > 0 or (m == 0 and which == 0)
            rows.append((4 * i, 4 * i + 1) if upper else (4 * i + 2, 4 * i + 3))
            sign.append(1.0 if (m > 0 or (m == 0 and which == 1)) else -1.0)
            is_min.append(m != 0)
    return np.array(rows, int).reshape(-1, 2), np.array(sign), np.array(is_min, bool)


def _target(j: int, mode: tuple, exit_index: int) -> tuple:
    """The contact modes after exit function ``exit_index`` of contact ``j`` fired."""
    new = list(mode)
    new[j] = 0 if mode[j] != 0 else (+1 if exit_index == 0 else -1)
    return tuple(new)


@dataclass
class _Mode:
    """One contact mode's cached discretisation for the grid step ``dt``."""

    M: np.ndarray  # (n + 1, n + 1)
    phi: np.ndarray  # Phi(dt)
    half: np.ndarray  # Phi(dt / 2)
    LM: np.ndarray  # (4 nc, n + 1): d/dt of the contact functions, L M
    taylor: np.ndarray  # ((K + 1) (n + 1), n + 1): (M dt)^k / k!, k = 0 .. K, stacked
    _stacked: np.ndarray | None = None
    _c: tuple | None = None

    def c_arrays(self, dt: float) -> tuple:
        """What the C loop reads of this mode: ``Phi^T``, ``Phi(dt / 2)^T``, ``L M`` and ``M dt`` in compressed
        rows (row pointers, columns, values); made at first use."""
        if self._c is None:
            Mdt = self.M * dt
            rows, cols = np.nonzero(Mdt)
            indptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=Mdt.shape[0]))]).astype(np.intc)
            self._c = (np.ascontiguousarray(self.phi.T), np.ascontiguousarray(self.half.T),
                       np.ascontiguousarray(self.LM), indptr, cols.astype(np.intc),
                       np.ascontiguousarray(Mdt[rows, cols]))
        return self._c

    @property
    def stacked(self) -> np.ndarray:
        """``(BLOCK (n + 1), n + 1)``: ``Phi^1 .. Phi^BLOCK`` stacked (made at first use)."""
        if self._stacked is None:
            powers = np.empty((BLOCK, *self.phi.shape))
            powers[0] = self.phi
            for j in range(1, BLOCK):
                powers[j] = self.phi @ powers[j - 1]
            self._stacked = powers.reshape(-1, self.phi.shape[1])
        return self._stacked


@dataclass
class Segment:
    """States of one propagation call.

    Attributes
    ----------
    z0 : (n + 1,) array
        The start.
    Z : (n + 1, nb) array
        ``z`` on the grid.
    mids : (n + 1, nb) array
        ``z`` at the middle of every step that has no event (``regular``).
    regular : (nb,) bool array
    nodes : list of (j, weights, Z)
        Quadrature nodes of the steps with events: step ``j`` (0-based, the step ending
        at sample ``j``) gets ``sum_i weights[i] * q(Z[:, i])`` (Simpson's rule on every
        piece between events; weights in s).
    events : list of (tau, contact, mode_before, mode_after)
        Contact events, ``tau`` [s] from the call's start.
    mode : tuple
        The contact modes at the end.
    """

    z0: np.ndarray
    Z: np.ndarray
    mids: np.ndarray
    regular: np.ndarray
    nodes: list = field(default_factory=list)
    events: list = field(default_factory=list)
    mode: tuple = ()


class Propagator:
    """Exact grid propagation of ``dz/dt = M(mode) z`` with dead-zone :class:`Contact` events.

    Parameters
    ----------
    matrix : callable(mode) -> (n + 1, n + 1) array
        ``M_m`` of a tuple of contact modes (+1, 0, -1 per contact).
    contacts : list of Contact
    dt : float
        Grid step [s].
    event_tol : float
        Event-time tolerance [s] (Brent's method on the in-step solution).
    kernel : {"auto", "c", "python"}
        The grid loop (:data:`KERNELS`); ``"c"`` raises :class:`SolverError` without a C compiler.
    """

    def __init__(self, matrix, contacts: list[Contact], dt: float, event_tol: float = 1e-12, kernel: str = "auto"):
        self.matrix, self.contacts, self.dt, self.event_tol = matrix, list(contacts), float(dt), event_tol
        self.L = (np.vstack([c.rows() for c in contacts]) if contacts
                  else np.zeros((0, 0)))
        self._modes: dict[tuple, _Mode] = {}
        self.counters = {"steps": 0, "events": 0, "suspect_steps": 0, "modes": 0}
        if kernel not in KERNELS:
            raise ValueError(f"kernel must be one of {', '.join(KERNELS)}, not {kernel!r}")
        self._lib = None if kernel == "python" else _c_kernel(required=kernel == "c")
        self._table = None  # the mode table as the C loop reads it, rebuilt when a mode is added

    @property
    def kernel(self) -> str:
        """``"c"`` or ``"python"``: which grid loop runs (a system beyond the C loop's fixed sizes, 127
        states or 16 contacts, runs the Python one)."""
        return "python" if self._lib is None else "c"

    # ----------------------------------------------------------------- modes
    def mode_of(self, z: np.ndarray) -> tuple:
        """The contact modes at the state ``z``."""
        return tuple(int(v) for v in classify(self.L @ z)) if self.contacts else ()

    def _get(self, mode: tuple) -> _Mode:
        cached = self._modes.get(mode)
        if cached is None:
            M = np.asarray(self.matrix(mode), float)
            cached = self._modes[mode] = _Mode(M, expm(M * self.dt), expm(M * self.dt / 2),
                                               self.L @ M if self.contacts else np.zeros((0, M.shape[1])),
                                               taylor_terms(M, self.dt).reshape(-1, M.shape[1]))
            self.counters["modes"] += 1
        return cached

    # ------------------------------------------------------------- in a step
    def _series(self, mode: tuple, z: np.ndarray) -> np.ndarray:
        """``P`` with ``z(sigma dt) = sum_k sigma^k P[k]`` from ``z`` in ``mode``: ``P[k] = (M dt)^k z / k!``."""
        return (self._get(mode).taylor @ z).reshape(-1, z.size)

    def _first_exit(self, mode: tuple, z: np.ndarray, span: float, armed: np.ndarray):
        """The first exit of ``mode`` within ``(0, span]`` from ``z``: ``(s, contact, exit_index, P)`` or ``None``."""
        P = self._series(mode, z)
        Lc = P @ self.L.T  # (K + 1, 4 nc): the contact functions' polynomial coefficients in s / dt
        sig = np.linspace(0.0, span / self.dt, FINE)
        V = np.vander(sig, len(P), increasing=True) @ Lc  # (FINE, 4 nc)
        E = exit_values(V.T, mode)  # (2 nc, FINE)
        E[~armed, :] = np.where(E[~armed, :] > 0, E[~armed, :], np.inf)  # disarmed until positive ...
        if (~armed).any():
            # ... and armed from the first fine point at which they are
            for r in np.flatnonzero(~armed):
                pos = np.flatnonzero(E[r] < np.inf)
                if pos.size:
                    E[r, :pos[0]] = np.inf
                    E[r, pos[0]:] = exit_values(V[pos[0]:].T, mode)[r]
        hit = np.flatnonzero((E[:, 1:] <= 0).any(axis=0))
        if not hit.size:
            return None
        j = int(hit[0]) + 1
        lo, hi = sig[j - 1], sig[j]
        best = None
        for r in np.flatnonzero(E[:, j] <= 0):
            root = self._exit_root(mode, r, Lc, V[j - 1], V[j], lo, hi)
            if best is None or root < best[0]:
                best = (root, r)
        root, r = best
        s = min(span, root * self.dt)
        return s, r // 2, r % 2, P

    def _exit_root(self, mode: tuple, r: int, Lc: np.ndarray, va: np.ndarray, vb: np.ndarray, lo: float,
                   hi: float) -> float:
        """Where exit function ``r`` of ``mode`` reaches zero in ``[lo, hi]`` (fractions of ``dt``).

        The exit function is the min or max of two signed contact functions
        (:func:`exit_values`); ``va``, ``vb`` are the contact functions at ``lo`` and ``hi``,
        ``Lc`` their polynomial coefficients. A min reaches zero with the first of its
        parts, a max with the last.
        """
        layout, signs, is_min = _exit_layout(tuple(mode))
        m, sign = mode[int(r) // 2], signs[r]
        roots = []
        for row in layout[r]:
            a, b = sign * va[row], sign * vb[row]
            if m != 0 and b > 0:
                continue  # a min: this part did not reach zero
            if a <= 0:
                roots.append(lo)
                continue
            coeffs = (sign * Lc[:, row]).tolist()[::-1]

            def g(x, c=coeffs):
                acc = 0.0
                for ck in c:
                    acc = acc * x + ck
                return acc
            roots.append(brentq(g, lo, hi, xtol=self.event_tol / self.dt, maxiter=200) if b <= 0 else hi)
        return min(roots) if m != 0 else max(roots)

    def _suspect(self, mode: tuple, L0: np.ndarray, L1: np.ndarray, D0: np.ndarray, D1: np.ndarray) -> np.ndarray:
        """Steps (columns) in which a contact function may cross zero and return.

        Each function's cubic Hermite interpolant from its values and rates at the
        step's ends (``L0``, ``L1``, ``D0``, ``D1``: rows functions, columns steps) is
        within ``(rho dt)^4 / 384`` of it, relative to its swing; a step is suspect if
        the cubic's extremum inside reaches zero, or comes within :data:`GRAZE_MARGIN`
        of the swing of it.
        """
        # an extremum inside needs the rate towards zero at the start and away from it at the end
        cand = ((L0 > 0) == (L1 > 0)) & (np.sign(L0) * D0 < 0) & (np.sign(L1) * D1 > 0)
        out = np.zeros(L0.shape[1], bool)
        if not cand.any():
            return out
        l0, l1, a, b = L0[cand], L1[cand], D0[cand] * self.dt, D1[cand] * self.dt  # slopes in the step fraction
        # p(s) = l0 + a s + c2 s^2 + c3 s^3 with p(1) = l1, p'(1) = b; p'(s) = a + 2 c2 s + 3 c3 s^2
        c3 = a + b + 2 * (l0 - l1)
        c2 = 3 * (l1 - l0) - 2 * a - b
        sq = np.sqrt(np.maximum(c2 ** 2 - 3 * a * c3, 0.0))
        cubic = np.abs(c3) > 1e-12 * (np.abs(c2) + np.abs(a))
        with np.errstate(divide="ignore", invalid="ignore"):
            # the root of p' that is a minimum of sign(l0) p; a quadratic's vertex when c3 vanishes
            r = np.where(cubic, (-c2 + np.sign(l0) * sq) / (3 * c3), -a / (2 * c2))
        r = np.clip(np.nan_to_num(r, nan=0.5), 0.0, 1.0)
        p = l0 + r * (a + r * (c2 + r * c3))
        swing = np.abs(l0) + np.abs(l1) + np.abs(a) + np.abs(b)
        bad = (np.sign(p) != np.sign(l0)) | (np.abs(p) < GRAZE_MARGIN * swing)
        out[np.nonzero(cand)[1][bad]] = True
        return out

    def _probe_time(self, rest: float) -> float:
        """How long after an event [s] the new mode is probed for an exit straight back.

        A thousandth of the ``rest`` of the step, but no less than :data:`PROBE_EVENT_TOLS`
        event tolerances: the located event leaves its contact function up to its rate times
        ``event_tol`` from zero, and a probe closer than that cannot tell a crossing from a graze.
        """
        return min(rest, max(rest / 1e3, PROBE_EVENT_TOLS * self.event_tol))

    # ----------------------------------------------------------------- grid
    def _in_step(self, mode: tuple, z: np.ndarray, span: float, j: int, t0: float, seg: Segment):
        """Propagate ``span`` seconds from ``z`` in and across modes (a suspect step): ``(z_end, mode)``."""
        armed = np.ones(2 * len(self.contacts), bool)
        done = 0.0
        for _ in range(MAX_SWITCHES):
            rest = span - done
            found = self._first_exit(mode, z, rest, armed) if self.contacts else None
            s = rest if found is None else found[0]
            P = found[3] if found is not None else self._series(mode, z)
            powers = (s / self.dt) ** np.arange(len(P))
            z_end = powers @ P
            z_mid = (powers * 0.5 ** np.arange(len(P))) @ P
            seg.nodes.append((j, np.array([s, 4 * s, s]) / 6, np.column_stack([z, z_mid, z_end])))
            z, done = z_end, done + s
            if found is None or done >= span - 1e-15 * span:
                return z, mode
            contact, which = found[1], found[2]
            new = _target(contact, mode, which)
            back = (2 * contact) + (0 if mode[contact] > 0 else 1)  # the exit of ``new`` that leads back
            Pn = self._series(new, z)
            probe = ((self._probe_time(span - done) / self.dt) ** np.arange(len(Pn))) @ Pn
            E_now = exit_values((self.L @ z).reshape(-1, 1), new)[:, 0]
            E_probe = exit_values((self.L @ probe).reshape(-1, 1), new)[:, 0]
            if E_now[back] <= 0 and E_probe[back] <= 0:
                # a graze: the new mode would be left at once, back into this one; stay, and
                # wait for the exit that touched zero to become positive again (disarmed even
                # if the root left it a rounding error above zero, so that the step goes on)
                armed = exit_values((self.L @ z).reshape(-1, 1), mode)[:, 0] > 0
                armed[2 * contact + (which if mode[contact] == 0 else np.arange(2))] = False
                continue
            seg.events.append((t0 + done, self.contacts[contact].name, mode[contact], new[contact]))
            self.counters["events"] += 1
            mode = new
            # the new mode's exits that are not positive at the event (rising through zero) wait until they are
            armed = E_now > 0
        raise self._chatter(t0 + done, contact)

    def _chatter(self, t: float, contact: int) -> SolverError:
        return SolverError(f"contact events chatter: {MAX_SWITCHES} mode changes within one step of {self.dt:g} s, "
                           f"{t:.9g} s after the start of this call (last contact: {self.contacts[contact].name})")

    def propagate(self, z: np.ndarray, nb: int, last: float | None = None) -> Segment:
        """``z`` on ``nb`` grid steps of ``dt`` (the last one ``last`` [s] long if given)."""
        with single_threaded_blas():
            return self._propagate(z, nb, last) if self._lib is None else self._propagate_c(z, nb, last)

    def _c_table(self) -> tuple:
        """The mode table as ``pwa_run`` takes it: codes and per-mode pointers (kept alive with their arrays)."""
        if self._table is None or len(self._table[0]) != len(self._modes):
            modes = list(self._modes.items())
            codes = np.array([_code(m) for m, _ in modes], np.int64)
            arrays = list(zip(*[md.c_arrays(self.dt) for _, md in modes]))
            ptrs = [(ctypes.c_void_p * len(modes))(*[a.ctypes.data for a in group]) for group in arrays]
            K = np.array([md.taylor.shape[0] // md.taylor.shape[1] - 1 for _, md in modes], np.intc)
            self._table = (codes, ptrs, K, arrays)
        return self._table

    def _propagate_c(self, z: np.ndarray, nb: int, last: float | None) -> Segment:
        """:meth:`_propagate` by the loop in C (``pwa_loop.c``): the same algorithm, the same :class:`Segment`."""
        N, nc = z.size, len(self.contacts)
        L = np.ascontiguousarray(self.L if nc else np.zeros((0, N)))
        mode = np.array(self.mode_of(z) if nc else (), np.intc)
        zc = np.array(z, float)
        Z, mids, regular = np.empty((nb, N)), np.empty((nb, N)), np.zeros(nb, np.uint8)
        cap_nodes, cap_events = 64 + nb // 8, 64 + nb // 8
        node_j, node_s, node_z = np.empty(cap_nodes, np.intc), np.empty(cap_nodes), np.empty((cap_nodes, 3, N))
        ev = (np.empty(cap_events), np.empty(cap_events, np.intc), np.empty(cap_events, np.intc),
              np.empty(cap_events, np.intc))
        j, n_nodes, n_events = ctypes.c_int(0), ctypes.c_int(0), ctypes.c_int(0)
        counters = np.zeros(2, np.int_)
        need, chatter_t, chatter_c = ctypes.c_int64(0), ctypes.c_double(0.0), ctypes.c_int(0)
        while True:
            self._get(tuple(int(m) for m in mode))  # the mode at the start of the step the loop goes on from
            codes, ptrs, K, _ = self._c_table()
            status = self._lib.pwa_run(
                N, nc, L, self.dt, self.event_tol, float(PROBE_EVENT_TOLS), GRAZE_MARGIN, FINE, MAX_SWITCHES,
                len(codes), codes, *ptrs, K, zc, mode, ctypes.byref(j), nb, -1.0 if last is None else float(last),
                Z, mids, regular, cap_nodes, ctypes.byref(n_nodes), node_j, node_s, node_z, cap_events,
                ctypes.byref(n_events), *ev, counters, ctypes.byref(need), ctypes.byref(chatter_t),
                ctypes.byref(chatter_c))
            if status == 0:
                break
            if status == 1:
                self._get(_decode(need.value, nc))
            elif status == 2:
                cap_nodes, cap_events = 2 * cap_nodes, 2 * cap_events
                node_j, node_s, node_z = (np.resize(a, (cap_nodes, *a.shape[1:])) for a in (node_j, node_s, node_z))
                ev = tuple(np.resize(a, cap_events) for a in ev)
            elif status == 3:
                raise self._chatter(chatter_t.value, chatter_c.value)
            else:  # beyond the C loop's fixed sizes (pwa_loop.c: MAXN, MAXC, MAXK)
                self._lib = None
                return self._propagate(z, nb, last)
        seg = Segment(z.copy(), Z.T.copy(), mids.T.copy(), regular.astype(bool))
        for k in range(n_nodes.value):
            s = node_s[k]
            seg.nodes.append((int(node_j[k]), np.array([s, 4 * s, s]) / 6, node_z[k].T.copy()))
        names = [c.name for c in self.contacts]
        seg.events = [(float(ev[0][k]), names[ev[1][k]], int(ev[2][k]), int(ev[3][k])) for k in range(n_events.value)]
        seg.mode = tuple(int(m) for m in mode)
        self.counters["suspect_steps"] += int(counters[0])
        self.counters["events"] += int(counters[1])
        self.counters["steps"] += nb
        return seg

    def _propagate(self, z: np.ndarray, nb: int, last: float | None) -> Segment:
        mode = self.mode_of(z)
        seg = Segment(z.copy(), np.empty((z.size, nb)), np.empty((z.size, nb)), np.zeros(nb, bool))
        Z = seg.Z
        j = 0
        nc = len(self.contacts)
        # blocks grow from a few steps after an event (events come in bursts) to BLOCK
        size = BLOCK
        while j < nb:
            if last is not None and j == nb - 1:
                z, mode = self._in_step(mode, z, last, j, j * self.dt, seg)
                Z[:, j] = z
                j += 1
                continue
            m = self._get(mode)
            nblk = min(size, nb - j - (last is not None))
            size = min(BLOCK, 2 * size)
            Zb = (m.stacked[: nblk * z.size] @ z).reshape(nblk, z.size).T  # (n + 1, nblk)
            ok = nblk
            if nc:
                Zs = np.column_stack([z, Zb])
                Lb, Db = self.L @ Zs, m.LM @ Zs
                modes = classify(Lb[:, 1:])
                bad = (modes != np.array(mode)[:, None]).any(axis=0)
                bad |= self._suspect(mode, Lb[:, :-1], Lb[:, 1:], Db[:, :-1], Db[:, 1:])
                first = np.flatnonzero(bad)
                ok = int(first[0]) if first.size else nblk
            if ok:
                seg.mids[:, j: j + ok] = m.half @ np.column_stack([z, Zb[:, : ok - 1]])
                seg.regular[j: j + ok] = True
                Z[:, j: j + ok] = Zb[:, :ok]
                z = Zb[:, ok - 1]
                j += ok
            if ok < nblk:
                size = 8
                self.counters["suspect_steps"] += 1
                z, mode = self._in_step(mode, z, self.dt, j, j * self.dt, seg)
                Z[:, j] = z
                j += 1
        self.counters["steps"] += nb
        seg.mode = mode
        return seg


def _code(mode: tuple) -> int:
    """A tuple of contact modes as the C loop codes it: ``sum_i (m_i + 1) 3^i``."""
    return sum((m + 1) * 3 ** i for i, m in enumerate(mode))


def _decode(code: int, nc: int) -> tuple:
    return tuple(int(code // 3 ** i % 3) - 1 for i in range(nc))


@lru_cache(maxsize=2)
def _c_kernel(required: bool = False):
    """The compiled grid loop (``pwa_loop.c``), or ``None`` without a C compiler (``required``: raise instead)."""
    try:
        path = compiled_library([], flags=C_LOOP_FLAGS, extra_source=files("dctctrl").joinpath("pwa_loop.c").read_text(
            encoding="utf-8"), name="pwa_loop")
    except SolverError:
        if required:
            raise
        return None
    lib = ctypes.CDLL(str(path))
    dbl, i32, i64 = (np.ctypeslib.ndpointer(t, flags="C_CONTIGUOUS") for t in (np.float64, np.intc, np.int64))
    u8, lng = np.ctypeslib.ndpointer(np.uint8, flags="C_CONTIGUOUS"), np.ctypeslib.ndpointer(np.int_,
                                                                                             flags="C_CONTIGUOUS")
    c_int, c_dbl, ptr = ctypes.c_int, ctypes.c_double, ctypes.c_void_p
    lib.pwa_run.restype = c_int
    lib.pwa_run.argtypes = [c_int, c_int, dbl, c_dbl, c_dbl, c_dbl, c_dbl, c_int, c_int, c_int, i64, ptr, ptr, ptr,
                            ptr, ptr, ptr, i32, dbl, i32, ctypes.POINTER(c_int), c_int, c_dbl, dbl, dbl, u8, c_int,
                            ctypes.POINTER(c_int), i32, dbl, dbl, c_int, ctypes.POINTER(c_int), dbl, i32, i32, i32,
                            lng, ctypes.POINTER(ctypes.c_int64), ctypes.POINTER(c_dbl), ctypes.POINTER(c_int)]
    return lib


def quadrature(seg: Segment, q, dt: float) -> np.ndarray:
    """Cumulative quadratures ``(nq, nb)`` on the grid of ``seg`` of the integrand ``q``.

    ``q`` maps ``(n + 1, k)`` states to ``(nq, k)`` integrands. Simpson's rule on
    every step of length ``dt`` [s] without events, and on every piece between the
    events of the others.
    """
    nb = seg.Z.shape[1]
    reg = np.flatnonzero(seg.regular)
    ends = np.column_stack([seg.z0, seg.Z])
    pieces = [n[2] for n in seg.nodes]
    Q = np.asarray(q(np.column_stack([ends, seg.mids[:, reg], *pieces])))
    Qe, Qm = Q[:, : nb + 1], Q[:, nb + 1: nb + 1 + reg.size]
    per = np.zeros((Q.shape[0], nb))
    per[:, reg] = dt / 6 * (Qe[:, reg] + 4 * Qm + Qe[:, reg + 1])
    at = nb + 1 + reg.size
    for j, w, Zp in seg.nodes:
        per[:, j] += Q[:, at: at + Zp.shape[1]] @ w
        at += Zp.shape[1]
    return np.cumsum(per, axis=1)


def taylor_terms(M: np.ndarray, dt: float) -> np.ndarray:
    """``(M dt)^k / k!`` for ``k = 0 .. K``, ``(K + 1, n, n)``, with ``K`` where the terms vanish.

    The terms are judged on the balanced matrix (a diagonal similarity, as
    ``expm`` scales): a state's entries differ by many orders of magnitude
    (angles against speeds), so the raw norms say little. For any step ``s <= dt``
    the series ``sum_k (s/dt)^k T_k`` then equals ``expm(M s)`` to rounding.

    Raises
    ------
    RuntimeError
        No convergence by :data:`MAX_ORDER` (``dt`` far beyond the fastest mode's time scale).
    """
    B = M * dt
    _, (scale, _) = matrix_balance(B, permute=False, separate=True)
    Bb = B / scale[:, None] * scale[None, :]
    terms = [np.eye(M.shape[0])]
    for k in range(1, MAX_ORDER + 1):
        terms.append(terms[-1] @ Bb / k)
        if np.abs(terms[-1]).sum(axis=0).max() < 1e-17:
            break
    else:
        raise RuntimeError(f"the Taylor series of a contact mode does not converge over {dt:g} s")
    return np.array(terms) * scale[None, :, None] / scale[None, None, :]


def taylor_check(M: np.ndarray, z: np.ndarray, span: float, dt: float) -> float:
    """Largest relative difference between the series of :func:`taylor_terms` and ``expm`` over ``span`` [s]."""
    T = taylor_terms(M, dt)
    approx = np.einsum("k,kij,j->i", (span / dt) ** np.arange(len(T)), T, z)
    ref = expm(M * span) @ z
    return float(np.max(np.abs(approx - ref)) / (np.abs(ref).max() + 1e-300))
