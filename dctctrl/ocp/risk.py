"""Risk measures of a sample of clonk values, and the sample quantile of the engagement time.

A robust design minimises a risk measure of the clonk over a scenario set drawn from
the parameter distribution (:mod:`dctctrl.spread`). Each scenario has equal weight
``1/S``. Units are those of the values (rad/s for the clonk, s for times).

* :func:`cvar` is the conditional value at risk (Rockafellar and Uryasev 2000): the
  mean of the worst ``1 - alpha`` fraction of the scenarios, with the scenario that
  straddles the ``alpha`` quantile counted in part. ``cvar(c, 0) = mean(c)``, and as
  ``alpha`` approaches 1 it approaches ``max(c)``.
* :class:`RiskMeasure` blends the mean and the upper tail,
  ``rho(c) = (1 - weight) mean(c) + weight CVaR_alpha(c)``: ``weight = 0`` is the mean
  (risk neutral), ``weight = 1`` the tail alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dctctrl.errors import InputError


def _finite(values, what: str) -> np.ndarray:
    v = np.asarray(values, dtype=float).ravel()
    if v.size == 0:
        raise ValueError(f"{what}: no values")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{what}: the values must be finite")
    return v


def cvar(values, alpha: float) -> float:
    """The conditional value at risk at level ``alpha`` of equally weighted ``values``.

    ``CVaR_alpha = min_eta eta + E[(c - eta)+] / (1 - alpha)``, whose minimiser ``eta`` is
    the ``alpha`` quantile (the value at risk). On ``S`` equal-weight scenarios it is the
    mean of the largest ``(1 - alpha) S`` values, a fractional one counted in part.
    """
    if not 0.0 <= alpha < 1.0:
        raise ValueError(f"cvar: alpha = {alpha!r} must be in [0, 1)")
    v = np.sort(_finite(values, "cvar"))[::-1]  # worst first
    tail = (1.0 - alpha) * v.size  # scenarios' worth of probability in the tail
    whole = int(math.floor(tail + 1e-12))
    total = v[:whole].sum()
    if whole < v.size and tail > whole:
        total += (tail - whole) * v[whole]
    return float(total / tail)


def quantile(values, q: float) -> float:
    """The ``q`` quantile of ``values`` (linear between order statistics, as ``numpy.quantile``)."""
    if not 0.0 <= q <= 1.0:
        raise ValueError(f"quantile: q = {q!r} must be in [0, 1]")
    return float(np.quantile(_finite(values, "quantile"), q))


@dataclass(frozen=True)
class RiskMeasure:
    """``rho(c) = (1 - weight) mean(c) + weight CVaR_alpha(c)`` of a clonk sample [rad/s].

    Attributes
    ----------
    alpha : float
        Level of the tail [-], in [0, 1): 0.75 is the worst quarter of the scenarios (on 16
        scenarios, the worst four: a tail that a design set of that size resolves).
    weight : float
        Weight of the tail [-], in [0, 1].
    """

    alpha: float = 0.75
    weight: float = 0.5

    def __post_init__(self):
        for name, value, hi_open in (("alpha", self.alpha, True), ("weight", self.weight, False)):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            if not ok or value < 0 or (value >= 1 if hi_open else value > 1):
                raise InputError(f"risk {name} = {value!r} must be in [0, {'1)' if hi_open else '1]'}")

    def __call__(self, values) -> float:
        v = _finite(values, "risk")
        return float((1.0 - self.weight) * v.mean() + self.weight * cvar(v, self.alpha))

    def describe(self) -> str:
        if self.weight == 0:
            return "mean"
        if self.weight == 1:
            return f"CVaR{self.alpha * 100:g}"
        return f"{1 - self.weight:g} mean + {self.weight:g} CVaR{self.alpha * 100:g}"
