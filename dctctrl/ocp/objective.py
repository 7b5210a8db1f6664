"""What the OCP minimises: the objective, its bounds, and the exact-penalty merit of an iterate.

:class:`Objective` states the cost and its bounds (engagement time, clonk, sleeve force);
:func:`_merit` is the trust region's exact-penalty merit of an iterate or of the model,
:func:`_feasibility` the cost of an iterate that meets the bounds.

Units: SI (s, rad/s, N); the merit's penalties are in its own units, stated at each constant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dctctrl.errors import InputError
from dctctrl.ocp.shooting import _Shot


@dataclass(frozen=True)
class Objective:
    """What the OCP minimises, and its bounds.

    Attributes
    ----------
    kind : {"clonk", "time", "weighted"}
        ``clonk``: the post-lockup clonk subject to engagement time <= ``max_time_s``;
        ``time``: the engagement time subject to clonk <= ``max_clonk_rad_s``;
        ``weighted``: clonk [rad/s] + ``weight`` [rad/s per s] x engagement time [s].
    max_time_s : float or None
        [s]
    max_clonk_rad_s : float or None
        [rad/s]
    weight : float
        [rad/s per s]
    max_second_bump : float or None
        Optional bound on the second-bump ratio [-]: the peak sleeve axial force in dog
        indexing at most this times the peak in blocking (:func:`dctctrl.measures.second_bump_ratio`;
        the industry's target is 1/3).
    max_sleeve_force_n : float or None
        Optional bound on the peak sleeve axial force from the command to lock-up [N].
    """

    kind: str = "clonk"
    max_time_s: float | None = None
    max_clonk_rad_s: float | None = None
    weight: float = 0.0
    max_second_bump: float | None = None
    max_sleeve_force_n: float | None = None

    def __post_init__(self):
        if self.kind not in ("clonk", "time", "weighted"):
            raise InputError(f"objective kind must be clonk, time or weighted, got {self.kind!r}")
        need = {"clonk": "max_time_s", "time": "max_clonk_rad_s"}.get(self.kind)
        if need and not (isinstance(getattr(self, need), (int, float)) and getattr(self, need) > 0):
            raise InputError(f"objective {self.kind!r} needs {need} > 0, got {getattr(self, need)!r}")
        for name in ("max_second_bump", "max_sleeve_force_n"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"objective bound {name} must be a finite number > 0, got {v!r}")

    @property
    def force_bounds(self) -> bool:
        """Whether the objective bounds the sleeve force (second-bump ratio or peak)."""
        return self.max_second_bump is not None or self.max_sleeve_force_n is not None

    def force_excess_n(self, forces: dict | None) -> list:
        """``[(name, excess [N])]`` of each force bound, positive where it is violated.

        ``forces`` maps :data:`FORCE_WINDOWS` names to their :class:`_Peak` (:func:`force_peaks`).
        The second bump reads ``F_dog - r F_blocking`` (no excess without both stages).
        """
        out = []
        if self.max_second_bump is not None:
            f_b, f_d = (forces or {}).get("blocking"), (forces or {}).get("dog_indexing")
            out.append(("second_bump", 0.0 if f_b is None or f_d is None
                        else f_d.value_n - self.max_second_bump * f_b.value_n))
        if self.max_sleeve_force_n is not None:
            f = (forces or {}).get("engagement")
            out.append(("sleeve_force", 0.0 if f is None else f.value_n - self.max_sleeve_force_n))
        return out

    def meets_force_bounds(self, forces: dict | None) -> bool:
        """Whether every sleeve-force bound holds within :data:`FORCE_TOL_N` (True without bounds)."""
        return all(e <= FORCE_TOL_N for _, e in self.force_excess_n(forces))


#: Exact penalties of the trust region's merit: clonk^2 [(rad/s)^2] per ms of engagement time beyond the
#: bound, and ms per (rad/s)^2 of clonk^2 beyond the bound. Both exceed the front's trade-off
#: (about 0.04 rad/s per ms, i.e. 0.02 (rad/s)^2 per ms at 0.25 rad/s) by far.
TIME_PENALTY, CLONK_PENALTY = 1.0, 1e3
#: Exact penalty of a sleeve-force bound's excess, in the merit's units per :data:`FORCE_SCALE_N` (large
#: against the clonk^2 a kN of force trades for on the front).
FORCE_PENALTY, FORCE_SCALE_N = 10.0, 1e3
#: Excess of a sleeve-force bound [N] that an optimum may keep (the force's event-located samples).
FORCE_TOL_N = 1.0


def _merit(objective: Objective, clonk_sq: float, t_lock: float, force_excess=()) -> float:
    """The exact-penalty merit of an iterate (or of the model) for ``objective``.

    ``force_excess``: the excess [N] of each sleeve-force bound (:meth:`Objective.force_excess_n`).
    """
    forces = FORCE_PENALTY * sum(max(0.0, e) for e in force_excess) / FORCE_SCALE_N
    if objective.kind == "clonk":
        return clonk_sq + TIME_PENALTY * 1e3 * max(0.0, t_lock - objective.max_time_s) + forces
    if objective.kind == "time":
        return 1e3 * t_lock + CLONK_PENALTY * max(0.0, clonk_sq - objective.max_clonk_rad_s ** 2) + forces
    return math.sqrt(max(clonk_sq, 0.0)) + objective.weight * t_lock + forces


def _force_rows(objective: Objective, shot: _Shot) -> list:
    """``[(excess [N], its derivative (n,))]`` of each sleeve-force bound at ``shot`` (with ``d_forces``)."""
    rows = []
    for name, excess in objective.force_excess_n(shot.forces):
        d = shot.d_forces
        if name == "second_bump":
            grad = (d["dog_indexing"] - objective.max_second_bump * d["blocking"]
                    if "blocking" in d and "dog_indexing" in d else np.zeros_like(shot.d_t_lock))
        else:
            grad = d.get("engagement", np.zeros_like(shot.d_t_lock))
        rows.append((excess, grad))
    return rows


def _shot_merit(objective: Objective, shot: _Shot) -> float:
    return _merit(objective, float(shot.clonk_sq.max()), shot.t_lock,
                  [e for _, e in objective.force_excess_n(shot.forces)])


def _feasibility(objective: Objective):
    """``shot -> cost`` of an iterate that meets the objective's bounds (1e-4 relative slack on time and
    clonk, :data:`FORCE_TOL_N` on a sleeve-force bound), else None."""
    def cost(shot: _Shot):
        if not objective.meets_force_bounds(shot.forces):
            return None
        clonk = float(np.sqrt(max(shot.clonk_sq.max(), 0.0)))
        if objective.kind == "clonk":
            return clonk if shot.t_lock <= objective.max_time_s * (1 + 1e-4) else None
        if objective.kind == "time":
            return shot.t_lock if clonk <= objective.max_clonk_rad_s * (1 + 1e-4) else None
        return clonk + objective.weight * shot.t_lock
    return cost
