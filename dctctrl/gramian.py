"""Post-lockup clonk as a quadratic form of the state at lock-up (no-backlash model).

After lock-up the no-backlash driveline is linear in the clonk band, so the squared
clonk metric of each propshaft element is a quadratic form of the state just after
the lock-up transfer: the finite-horizon observability Gramian of the
rigid-body-removed, band-passed element speed. An optimiser can use it as an exact,
cheap terminal cost instead of simulating the 100 ms window.

Construction, for element ``k`` with speed ratio ``r_k`` to the wheel ``T``:

* the engaged stage linearised at a nominal lock-up state ``x_nom`` (input ``u``,
  parameters ``p``): ``d(dx)/dt = A dx + f(x_nom)``, ``dx = x - x_nom``; the constant
  ``f(x_nom)`` (rigid-body acceleration, loads) is an extra state ``1``;
* the output ``y_k = omega_SHk - r_k omega_T`` (:func:`dctctrl.metrics.remove_rigid_body`);
* the stage parameters ``p_index`` (the offsets the lock-up transfer set from the
  state: where the gear was trapped, where the cone locked) are constant states
  ``dp`` of the cascade: the engaged springs see them as preloads, so two lock-ups
  at different offsets ring differently although their states look alike;
* the response of every unit ``z = [dx; dp; 1]`` sampled on the metric's own grid
  (100 kHz over the window; the exact transition ``exp(M / fs)`` per sample) and
  passed through the metric's own zero-phase band-pass
  (:func:`dctctrl.metrics.bandpass`, which is linear in its input, edge padding
  included): ``F_k``, one column per entry of ``z``;
* ``clonk_k^2 = z^T W_k z / window`` with ``W_k = window F_k^T F_k / m`` over the
  ``m`` samples, i.e. the discrete finite-horizon observability Gramian of the
  band-passed output.

Why the metric's own filter and not a continuous ``H(s)^2`` started at rest (by
Parseval the same energy for a response that starts and ends at zero): the
rigid-body-removed speeds do not start at zero at lock-up, and ``sosfiltfilt``'s
odd padding treats that start differently from a filter at rest. The continuous
form mispredicted the simulated clonk of a shaped optimum by 12% (0.1753 against
0.1996 rad/s); this one is within 0.3% of :func:`dctctrl.metrics.clonk` of a
simulation (the rest is the simulator's output interpolation).

Only the states the outputs depend on enter (the actuator's are decoupled after
lock-up). Checked against :func:`dctctrl.metrics.clonk` of a simulation from random
lock-up states in ``tests/test_gramian.py``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.linalg import expm

from dctctrl import metrics
from dctctrl.assembly import Model


@dataclass(frozen=True)
class ClonkGramian:
    """The clonk metric of each propshaft element as ``sqrt([dx; 1]^T W_k [dx; 1] / window)``.

    Attributes
    ----------
    W : (k, n + m + 1, n + m + 1) array
        One quadratic form per element, over the model's full state deviation, the
        deviation of the ``m`` parameters ``p_index`` and 1
        [(rad/s)^2 s per unit of the state squared].
    x_nominal : (n,) array
        The lock-up state the engaged model was linearised at.
    p_nominal : (m,) array
        The parameters ``p[p_index]`` it was linearised at.
    p_index : tuple of int
    elements : list of str
        Propshaft element bodies, ``W`` in this order.
    window : float
        The clonk window [s].
    """

    W: np.ndarray
    x_nominal: np.ndarray
    elements: list
    window: float
    p_nominal: np.ndarray = field(default_factory=lambda: np.zeros(0))
    p_index: tuple = ()

    def z(self, x_lock, p_lock=None) -> np.ndarray:
        """``[dx; dp; 1]`` of a lock-up state ``x_lock`` with parameter vector ``p_lock``."""
        dp = np.asarray(p_lock, float)[list(self.p_index)] - self.p_nominal if self.p_index else np.zeros(0)
        return np.concatenate([np.asarray(x_lock, float) - self.x_nominal, dp, [1.0]])

    def clonk_elements(self, x_lock, p_lock=None) -> np.ndarray:
        """Predicted clonk of every element [rad/s] for the state ``x_lock`` just after lock-up
        (``p_lock``: its parameter vector; needed when the Gramian has ``p_index``)."""
        z = self.z(x_lock, p_lock)
        return np.sqrt(np.maximum(np.einsum("i,kij,j->k", z, self.W, z), 0.0) / self.window)

    def clonk_max(self, x_lock, p_lock=None) -> float:
        """The metric's maximum over the elements [rad/s]."""
        return float(np.max(self.clonk_elements(x_lock, p_lock)))

    def expr(self, x_lock: ca.MX | ca.SX) -> list:
        """The squared clonk of each element times the window, as CasADi expressions of ``x_lock``
        (at the nominal parameters)."""
        z = ca.vertcat(x_lock - self.x_nominal, np.zeros(len(self.p_index)), 1)
        return [ca.bilin(ca.DM(Wk), z, z) for Wk in self.W]


def _output_rows(m: Model, elements, rigid_ratios: dict) -> np.ndarray:
    """``C`` with ``C @ x = omega_SHk - r_k omega_T`` for every element ``k``."""
    n = len(m.coordinates)
    C = np.zeros((len(elements), m.nx))
    for k, b in enumerate(elements):
        for body, sign in ((b, 1.0), ("T", -rigid_ratios[b])):
            i, s = m.coordinate_of(body)
            C[k, n + i] += sign * s
    return C


def _coupled_states(A: np.ndarray, C: np.ndarray) -> list[int]:
    """The states the outputs depend on, directly or through the dynamics (a reachability closure)."""
    seen = set(np.flatnonzero(np.any(C != 0, axis=0)))
    frontier = list(seen)
    while frontier:
        i = frontier.pop()
        for j in np.flatnonzero(A[i] != 0):
            if j not in seen:
                seen.add(int(j))
                frontier.append(int(j))
    return sorted(seen)


def _sampled_response(M: np.ndarray, C: np.ndarray, lift: np.ndarray, fs: float, window: float) -> np.ndarray:
    """``C exp(M t_j) lift`` on the metric's uniform grid ``t_j = j / fs`` over the window.

    Returns (m, k, nz): the outputs at every sample for every unit initial ``z``.
    The exact transition over one sample, ``exp(M / fs)``, is applied ``m - 1`` times.
    """
    m = int(np.floor(window * fs * (1.0 + 1e-12) + 1e-9)) + 1  # as metrics.resample_uniform
    step = expm(M / fs)
    S = lift.copy()
    Y = np.empty((m, C.shape[0], lift.shape[1]))
    for j in range(m):
        Y[j] = C @ S
        S = step @ S
    return Y


def clonk_gramian(m: Model, p, x_nominal, u, elements, rigid_ratios: dict, window: float = metrics.CLONK_WINDOW_S,
                  band=metrics.CLONK_BAND_HZ, order: int = metrics.CLONK_ORDER, p_index=(),
                  fs: float = metrics.FS_MAX_HZ) -> ClonkGramian:
    """The clonk Gramians of the engaged model ``m`` about the lock-up state ``x_nominal``.

    Parameters
    ----------
    m : Model
        The engaged stage model (no backlash: linear in the clonk band).
    p, u : arrays
        Its parameter and input vectors.
    x_nominal : array
        A lock-up state (just after the transfer into ``m``).
    elements : list of str
        Propshaft element bodies.
    rigid_ratios : dict
        Rigid-body speed ratio of each element to the wheel ``T``.
    window, band, order, fs
        As :func:`dctctrl.metrics.clonk` [s, Hz, -, Hz]; its default rate is 100 kHz for the
        clonk band (:func:`dctctrl.metrics.default_fs`).
    p_index : sequence of int
        Entries of ``p`` that vary from one lock-up to the next (the stage offsets);
        they become constant states of the cascade, so that ``W`` covers them.
    """
    x_nominal, p = np.asarray(x_nominal, float), np.asarray(p, float)
    p_index = tuple(int(i) for i in p_index)
    jac = ca.Function("A", [m.x_sym, m.u_sym, m.p_sym], [ca.jacobian(m.xdot_expr, m.x_sym),
                                                          ca.jacobian(m.xdot_expr, m.p_sym), m.xdot_expr])
    A_full, Bp_full, f0 = (np.asarray(v) for v in jac(x_nominal, u, p))
    C_full = _output_rows(m, elements, rigid_ratios)
    keep = _coupled_states(A_full, C_full)
    A, f0 = A_full[np.ix_(keep, keep)], f0.ravel()[keep]
    Bp = Bp_full[np.ix_(keep, list(p_index))]
    n, npar = len(keep), len(p_index)
    nz = m.nx + npar + 1
    # the cascade: d/dt [dx (kept); dp; 1] = M [dx; dp; 1]; dp and 1 are constant
    M = np.zeros((n + npar + 1, n + npar + 1))
    M[:n, :n], M[:n, n:n + npar], M[:n, -1] = A, Bp, f0
    lift = np.zeros((M.shape[0], nz))  # the cascade's initial state from z = [dx; dp; 1]
    lift[np.arange(n), keep] = 1.0
    lift[n + np.arange(npar), m.nx + np.arange(npar)] = 1.0
    lift[-1, -1] = 1.0
    C = np.zeros((len(elements), M.shape[0]))
    C[:, :n] = C_full[:, keep]
    Y = _sampled_response(M, C, lift, fs, window)
    # the metric's own filter, applied to the response of every unit z (it is linear in its input)
    F = metrics.bandpass(Y.reshape(Y.shape[0], -1), fs, band, order).reshape(Y.shape)
    W = window * np.einsum("jka,jkb->kab", F, F) / F.shape[0]
    return ClonkGramian(W, x_nominal, list(elements), float(window), p[list(p_index)], p_index)
