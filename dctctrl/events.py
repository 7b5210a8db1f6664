"""Event-located integration of one stage: the simulator's numerics, apart from the physics.

Three objects, each with one job (as diffrax separates solver, event and saving):

* the **solver** is a stage integrator from :mod:`dctctrl.integrators` (``grid`` and
  ``advance``);
* :class:`OutputGrid` says where samples go: every ``dt_out`` seconds, in chunks of
  at most ``chunk`` samples, with a sample exactly at every profile breakpoint so that
  no step straddles a jump or kink of the line pressure;
* :class:`EventLocator` finds the first guard crossing: guards are checked on the
  samples (a change from ``> 0`` to ``<= 0``), and the earliest zero is located to
  ``event_tol`` seconds by Brent's method on a time-scaled re-integration from the
  last sample before it.

:func:`integrate_chunk` combines them: one chunk of a stage, ending at the horizon,
a breakpoint or the first event.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq


#: A breakpoint this close to a grid sample [s] is that sample (the grid is ``t0 + k dt_out`` in floating point).
BREAK_ON_GRID_S = 1e-13


@dataclass
class Chunk:
    """One integrated chunk of a stage.

    Attributes
    ----------
    t : (n,) array
        Sample times [s]; the event time last if a guard fired.
    X : (nx, n) array
        States at ``t``.
    quad : (3,) array
        Quadratures [J] from the chunk start to ``t[-1]``: input work, dissipation, stored oil energy.
    guard : int or None
        Index of the guard that fired at ``t[-1]``.
    t0 : float
        The chunk start [s] (the time offset the stage functions took).
    """

    t: np.ndarray
    X: np.ndarray
    quad: np.ndarray
    guard: int | None
    t0: float


@dataclass(frozen=True)
class OutputGrid:
    """Samples every ``dt_out`` [s] in chunks of ``chunk``; an extra sample at each time in ``breaks`` [s]."""

    dt_out: float
    breaks: tuple = ()

    def samples(self, t: float, t_stop: float, chunk: int) -> int:
        """How many grid samples the chunk starting at ``t`` takes before ``t_stop``."""
        return min(chunk, max(1, int(math.ceil((t_stop - t) / self.dt_out - 1e-9))))

    def next_break(self, t: float) -> float | None:
        return next((b for b in self.breaks if b > t + 1e-15), None)


@dataclass(frozen=True)
class EventLocator:
    """Finds the first zero of the guards between two samples to ``event_tol`` [s]."""

    event_tol: float

    @staticmethod
    def first_crossing(G: np.ndarray) -> tuple[int, np.ndarray] | None:
        """``(k, guards)`` of the first sample ``k`` at which guards went from > 0 to <= 0.

        ``G`` holds the guards on the chunk start (column 0) and its samples. ``k == 0``:
        already past at the start.
        """
        if np.any(G[:, 0] <= 0):
            return 0, np.where(G[:, 0] <= 0)[0]
        crossed = (G[:, :-1] > 0) & (G[:, 1:] <= 0)  # column k - 1: between samples k - 1 and k
        first = np.flatnonzero(crossed.any(axis=0))
        return None if not first.size else (int(first[0]) + 1, np.where(crossed[:, first[0]])[0])

    def locate(self, integ, guards_at, x_prev, params, t_prev, t_next, which):
        """Earliest zero of the guards ``which`` in ``(t_prev, t_next]``.

        Parameters
        ----------
        integ : stage integrator (``advance(x, params + [t0], h)``)
        guards_at : callable(x, t) -> guard values
        x_prev, t_prev : state and time of the last sample before the crossing
        params : the stage functions' parameter vector (without the time offset)

        Returns
        -------
        t_event, x_event, quad_event, guard
            The state just past the zero (so that the guard reads <= 0 there) and the
            quadratures from ``t_prev``.
        """
        def state_at(h):
            if h <= 0:
                return x_prev, np.zeros(3)
            return integ.advance(x_prev, np.concatenate([params, [t_prev]]), h)

        def g(h, i):
            return float(guards_at(state_at(h)[0], t_prev + h)[i])

        span = t_next - t_prev
        best = None
        for i in which:
            if g(span, i) > 0:
                continue
            h = brentq(g, 0.0, span, args=(i,), xtol=self.event_tol, maxiter=200) if g(0.0, i) > 0 else 0.0
            if best is None or h < best[0]:
                best = (h, int(i))
        if best is None:
            # a grazing crossing: the one-step re-integration lands a hair on the positive side;
            # take the grid's word and place the event at the grid point
            return (t_next, *state_at(span), int(which[0]))
        h, i = best
        h = min(span, h + self.event_tol)
        xh, qh = state_at(h)
        return t_prev + h, xh, qh, i


def integrate_chunk(fns, x, params, t: float, t_stop: float, grid: OutputGrid, locator: EventLocator) -> Chunk:
    """Integrate one chunk of a stage from ``(t, x)``: to ``t_stop``, a breakpoint or the first event.

    ``fns`` is the stage's function set: ``integ`` (the solver), ``chunk`` (samples per
    call), ``g_batch(X, params, tau, t0)`` and ``g_one`` (the guards), ``has_guards``.
    """
    nb = grid.samples(t, t_stop, fns.chunk)
    p_t = np.concatenate([params, [t]])
    tg = t + grid.dt_out * np.arange(1, nb + 1)
    brk = grid.next_break(t)
    k = int(np.searchsorted(tg, brk)) if brk is not None and brk < tg[-1] - 1e-15 else nb
    if fns.has_guards and getattr(fns.integ, "locates_events", False):
        # a breakpoint on the chunk's last sample ends it as one inside it does
        at_break = brk is not None and (k < nb or abs(tg[-1] - brk) <= BREAK_ON_GRID_S)
        times = np.concatenate([tg[:min(k, nb - 1)], [brk]]) if at_break else tg
        return _to_event(fns, x, params, t, times, at_break, locator)
    if k < nb and abs(tg[k] - brk) <= BREAK_ON_GRID_S:
        # the breakpoint is a grid sample (a whole number of samples from the chunk start)
        X, Q = fns.integ.grid(x, p_t, k + 1)
        tg = np.concatenate([tg[:k], [brk]])
    elif k < nb:
        # stop the chunk exactly at a profile breakpoint: the grid samples before it, then
        # one hop from the last of them (integrating the whole chunk and then again from
        # its start to the breakpoint would cost three times the span)
        if k:
            X, Q = fns.integ.grid(x, p_t, k)
            x_last, t_last, q_last = X[:, -1], tg[k - 1], Q[:, -1]
        else:
            X, Q = np.empty((x.size, 0)), np.empty((3, 0))
            x_last, t_last, q_last = x, t, np.zeros(3)
        xb, qb = fns.integ.advance(x_last, np.concatenate([params, [t_last]]), brk - t_last)
        X, Q = np.column_stack([X, xb]), np.column_stack([Q, q_last + qb])
        tg = np.concatenate([tg[:k], [brk]])
    else:
        X, Q = fns.integ.grid(x, p_t, nb)
    fired = None
    if fns.has_guards:
        G = fns.g_batch(np.column_stack([x, X]), params, np.concatenate([[0.0], tg - t]), t)
        fired = locator.first_crossing(G)
    if fired is None:
        return Chunk(tg, X, Q[:, -1], None, t)
    k, which = fired
    if k == 0:
        return Chunk(np.array([t]), x.reshape(-1, 1), np.zeros(3), int(which[0]), t)
    x_prev, t_prev = (x, t) if k == 1 else (X[:, k - 2], tg[k - 2])
    q_prev = np.zeros(3) if k == 1 else Q[:, k - 2]
    t_ev, x_ev, q_ev, idx = locator.locate(fns.integ, _guards_at(fns, params), x_prev, params, t_prev, tg[k - 1],
                                           which)
    return Chunk(np.append(tg[:k - 1], t_ev), np.column_stack([X[:, :k - 1], x_ev]), q_prev + q_ev, idx, t)


def _guards_at(fns, params):
    """``(x, t) -> guards`` of the stage ``fns`` at one state and time, with the parameters ``params``."""
    def guards_at(xh, th):
        return fns.g_one(xh.reshape(-1, 1), params, np.zeros(1), th)[:, 0]

    return guards_at


def _to_event(fns, x, params, t: float, times: np.ndarray, at_break: bool, locator: EventLocator) -> Chunk:
    """:func:`integrate_chunk` on an integrator that stops at the first guard crossing itself.

    ``at_break``: the last of ``times`` is a profile breakpoint (the integrator stops short
    of it, and starts the next chunk anew). Its root finding places the event on CVODES'
    interpolant; the state it returns past the zero must read ``<= 0`` on the guard (the
    transfer's contract), or the event is located as on any other integrator, by Brent's
    method on a re-integration from the last sample before it.
    """
    guards_at = _guards_at(fns, params)
    past = np.flatnonzero(guards_at(x, t) <= 0)
    if past.size:
        return Chunk(np.array([t]), x.reshape(-1, 1), np.zeros(3), int(past[0]), t)
    X, Q, event = fns.integ.until_event(x, np.concatenate([params, [t]]), times - t, locator.event_tol, at_break)
    if event is None:
        return Chunk(times, X, Q[:, -1], None, t)
    h, x_ev, q_ev, i = event
    k = X.shape[1]
    if guards_at(x_ev, t + h)[i] > 0:
        x_prev, t_prev = (x, t) if k == 0 else (X[:, -1], times[k - 1])
        q_prev = np.zeros(3) if k == 0 else Q[:, -1]
        t_ev, x_ev, q_rel, i = locator.locate(fns.integ, guards_at, x_prev, params, t_prev, times[k], [i])
        return Chunk(np.append(times[:k], t_ev), np.column_stack([X, x_ev]), q_prev + q_rel, int(i), t)
    return Chunk(np.append(times[:k], t + h), np.column_stack([X, x_ev]), q_ev, int(i), t)
