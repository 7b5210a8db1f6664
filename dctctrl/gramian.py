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
* the band-pass :func:`dctctrl.metrics.clonk_filter_ss` (zero-phase: ``H(s)^2``, whose
  magnitude is that of ``sosfiltfilt``), started at rest;
* the stage parameters ``p_index`` (the offsets the lock-up transfer set from the
  state: where the gear was trapped, where the cone locked) are constant states
  ``dp`` of the cascade: the engaged springs see them as preloads, so two lock-ups
  at different offsets ring differently although their states look alike;
* ``clonk_k^2 = z^T W_k z / window`` with ``z = [dx; dp; 1]`` and
  ``W_k = integral_0^window exp(M^T t) C^T C exp(M t) dt`` (Van Loan's block
  exponential), ``M`` the cascade's matrix.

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


def _finite_gramian(M: np.ndarray, Q: np.ndarray, horizon: float) -> np.ndarray:
    """``integral_0^horizon exp(M^T t) Q exp(M t) dt``.

    Van Loan's block exponential over a step ``h`` short enough that ``|M| h <= 1``
    (over the whole horizon ``exp(-M^T T)`` overflows for the stiff, well-damped
    modes), then doubled: ``W(2h) = W(h) + Phi(h)^T W(h) Phi(h)``, ``Phi(2h) = Phi(h)^2``.
    """
    doublings = max(0, int(np.ceil(np.log2(max(np.linalg.norm(M, 1) * horizon, 1.0)))))
    h = horizon / 2.0 ** doublings
    n = M.shape[0]
    big = np.zeros((2 * n, 2 * n))
    big[:n, :n], big[:n, n:], big[n:, n:] = -M.T, Q, M
    E = expm(big * h)
    phi = E[n:, n:]
    W = phi.T @ E[:n, n:]
    for _ in range(doublings):
        W = W + phi.T @ W @ phi
        phi = phi @ phi
    return W


def clonk_gramian(m: Model, p, x_nominal, u, elements, rigid_ratios: dict, window: float = metrics.CLONK_WINDOW_S,
                  band=metrics.CLONK_BAND_HZ, order: int = metrics.CLONK_ORDER, p_index=()) -> ClonkGramian:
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
    window, band, order
        As :func:`dctctrl.metrics.clonk`.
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
    Af, Bf, Cf, _ = metrics.clonk_filter_ss(band, order, zero_phase=True)
    n, nf, npar = len(keep), Af.shape[0], len(p_index)
    nz = m.nx + npar + 1
    W = np.zeros((len(elements), nz, nz))
    for k in range(len(elements)):
        Ck = C_full[k, keep]
        # cascade state: [dx (kept), filter, dp, 1]
        M = np.zeros((n + nf + npar + 1, n + nf + npar + 1))
        M[:n, :n], M[:n, n + nf:n + nf + npar], M[:n, -1] = A, Bp, f0
        M[n:n + nf, :n], M[n:n + nf, n:n + nf] = Bf @ Ck[None, :], Af
        out = np.zeros((1, M.shape[0]))
        out[0, n:n + nf] = Cf
        G = _finite_gramian(M, out.T @ out, window)
        # the cascade's initial state from [dx; dp; 1]: dx, the filter at rest, dp and 1
        lift = np.zeros((M.shape[0], nz))
        lift[np.arange(n), keep] = 1.0
        lift[n + nf + np.arange(npar), m.nx + np.arange(npar)] = 1.0
        lift[-1, -1] = 1.0
        W[k] = lift.T @ (0.5 * (G + G.T)) @ lift
    return ClonkGramian(W, x_nominal, list(elements), float(window), p[list(p_index)], p_index)
