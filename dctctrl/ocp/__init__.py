"""Optimal line-pressure profiles: a multi-phase optimal control problem over the stage table.

The problem (BRIEF section 5): choose the line-pressure command ``p_L(t)``
that minimises the post-lockup propshaft clonk subject to an engagement time
``<= T`` (or the engagement time subject to a clonk bound, or a weighted sum).

* **Control.** ``p_L`` is piecewise linear on a uniform grid of knots
  (:class:`dctctrl.profiles.PiecewiseLinear`), each knot within ``[0,
  actuator.p_max]`` and every slope within ``actuator.p_rate_max``.
* **Phases.** The stages of :mod:`dctctrl.stages` up to lock-up. Each phase ends
  where its guard crosses zero (located by the simulator), its duration is free
  (a function of the control), and the transition follows the stage layer's
  ``reset`` and ``transfer``. There is no second copy of the synchronizer logic:
  the phases are the simulator's own stages.
* **Cost.** The clonk of the state just after the lock-up transfer, as the
  Gramian quadratic form of :mod:`dctctrl.gramian` (no backlash: exact, the engaged
  model being linear).
* **Transcription** (an object passed in, rockit's style): :class:`HybridShooting`,
  shooting through the phases on CVODES. Its derivatives are exact: forward
  sensitivities of every phase in the direction of every knot, carried across each
  event by the implicit-function rule for the event time (``g(x(t*)) = 0``) and the
  Jacobians of ``reset`` and ``transfer``. IPOPT (bundled with CasADi) solves the NLP.

The phase sequence is the one the shooting runs through. The warm start fixes the
sequence the OCP starts from; an iterate that runs through a different sequence is
a nonsmooth point of the NLP, and :func:`verify` reports an optimum whose sequence
differs from its warm start's (``sequence_changed``).

Why shooting and not collocation: a Radau collocation of the 36-state stage models
(stiff hydraulics, 5 kHz driveline modes, a regularised chamfer friction with an
eigenvalue near 1e8 1/s) needs steps of about 30 us; at even 125 us the NLP had 47,000
variables, IPOPT's factorisations took 4-8 s per iteration and 40 iterations did not
converge (measured on the reference model). The shooting has one variable per knot.

Units: SI throughout (Pa, s, rad/s).

The parts, each importing only those above it (the solvers name :class:`EngagementOCP` in
annotations only, under ``TYPE_CHECKING``):

* :mod:`dctctrl.ocp.shooting`: the transcription :class:`HybridShooting`, one phase's
  forward sensitivities, a shot of the phases and its sleeve-force peaks (:func:`force_peaks`);
* :mod:`dctctrl.ocp.objective`: :class:`Objective` and the exact-penalty merit;
* :mod:`dctctrl.ocp.solvers`: :func:`trust_region` (the default) and IPOPT on the shooting;
* :mod:`dctctrl.ocp.problem`: :class:`EngagementOCP`, its exact derivatives and ``solve``, and
  its :class:`Solution`;
* :mod:`dctctrl.ocp.baselines`: the constant-pressure baselines (:func:`constant_run`,
  :func:`minimum_time`, :func:`constant_of_time`, :func:`bisect_pressure`);
* :mod:`dctctrl.ocp.verification`: :func:`verify` on the full simulator, :func:`dominates`;
* :mod:`dctctrl.ocp.pareto`: the epsilon-constraint front (:func:`front`, :func:`boost_starts`).

Robust design, over a scenario set of the production spread on the backlash model, where
neither the Gramian nor the shooting's derivatives apply:

* :mod:`dctctrl.ocp.risk`: risk measures of a clonk sample (CVaR, mean plus tail) and quantiles;
* :mod:`dctctrl.ocp.families`: the event- and time-scheduled command families it searches;
* :mod:`dctctrl.ocp.robust`: the scenarios, the robust objective, the CMA-ES search and the
  robust front (import it as ``from dctctrl.ocp import robust``).
"""

from dctctrl.ocp.shooting import FORCE_WINDOWS, P_SCALE, HybridShooting, force_peaks
from dctctrl.ocp.objective import (CLONK_PENALTY, FORCE_PENALTY, FORCE_SCALE_N, FORCE_TOL_N, TIME_PENALTY,
                                   Objective)
from dctctrl.ocp.solvers import RADIUS_MAX, RADIUS_MIN, RADIUS_START, TrustRegionResult, trust_region
from dctctrl.ocp.problem import EngagementOCP, Solution
from dctctrl.ocp.baselines import (BASELINE_PRESSURES, BRACKET_RTOL, TIME_RTOL, Bisection, bisect_pressure,
                                   constant_of_time, constant_run, minimum_time)
from dctctrl.ocp.verification import CLONK_TOL, TIME_TOL, Verification, dominates, verify
from dctctrl.ocp.pareto import (BOOST_LEVELS, BOOST_LOW_PA, BOOST_SPAN, BOOST_STARTS, BOOST_SWITCHES, FrontPoint,
                                boost_starts, front)

__all__ = [
    "BASELINE_PRESSURES",
    "BOOST_LEVELS",
    "BOOST_LOW_PA",
    "BOOST_SPAN",
    "BOOST_STARTS",
    "BOOST_SWITCHES",
    "BRACKET_RTOL",
    "CLONK_PENALTY",
    "CLONK_TOL",
    "FORCE_PENALTY",
    "FORCE_SCALE_N",
    "FORCE_TOL_N",
    "FORCE_WINDOWS",
    "P_SCALE",
    "RADIUS_MAX",
    "RADIUS_MIN",
    "RADIUS_START",
    "TIME_PENALTY",
    "TIME_RTOL",
    "TIME_TOL",
    "Bisection",
    "EngagementOCP",
    "FrontPoint",
    "HybridShooting",
    "Objective",
    "Solution",
    "TrustRegionResult",
    "Verification",
    "bisect_pressure",
    "boost_starts",
    "constant_of_time",
    "constant_run",
    "dominates",
    "force_peaks",
    "front",
    "minimum_time",
    "trust_region",
    "verify",
]
