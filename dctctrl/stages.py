"""The hybrid description of a synchronizer-2 engagement: stages, guards, resets and transfers.

One table, built from the component graph of :mod:`dctctrl.powertrain`, that the
simulator runs (:mod:`dctctrl.simulate`) and an optimiser can take as its phases.
It holds no numerics: no integrator, output grid or root finder.

* A :class:`Stage` is one assembled model (``powertrain.build(..., "stage:<name>")``)
  with its guards ``g(x, u, p)`` and its output signals ``y(x, u, p)``. Every stage
  model takes the same parameter vector: the powertrain's parameters and the stage
  parameters of :data:`dctctrl.powertrain.STAGE_PARAMETERS`, in ``StageTable.p_names``
  order. The line-pressure profile enters only as the input ``p_L``.
* A :class:`Guard` *decreases* through zero at its event (the direction CVODES-style
  root finding reports reliably) and is positive inside its stage.
* An :class:`Edge` ``(stage, guard) -> (target, reset, transfer)``: ``reset(x, u, p)``
  returns the parameter vector of the target stage (the stage parameters set from
  the state at the event), ``transfer(x, p, p_next)`` the target's state. Both are
  CasADi ``Function``\\ s of symbols, gear ratios included, so an optimiser can
  differentiate through a transition.

The transfer keeps every body's position and gives each coordinate of the target
model the speed that conserves the angular momentum of the bodies it gathers (a
perfectly plastic impact where a coupling closes with relative speed); internal
states are carried by name, and one the source lacks starts at its default
(:data:`INTERNAL_DEFAULTS`).

Stick and slip (BRIEF section 3): the cone and the ring's lugs are unilateral
couplings with two sub-states each,

=====================  ======================  ==================================
stage                  cone (ring - gear)      ring - hub
=====================  ======================  ==================================
``blocking``           sliding, ``mu_dynamic``  on its lugs
``cone_lock``          stuck                   on its lugs
``ring_unblocking``    stuck                   turned by the chamfer
``unblocking_slip``    sliding, ``mu_dynamic``  turned by the chamfer
=====================  ======================  ==================================

and every change of one sub-state is an edge between two of these stages, so that a
cone breaking loose keeps the ring where it is. A cone that breaks loose slides the
way the other torques push the gear (``stage.cone_sign`` from the constraint torque);
since ``mu_dynamic <= mu_static`` (the loader enforces it) the slip then grows, and
at ``mu_dynamic == mu_static`` the cone slides on at zero slip with its torque at the
limit (Filippov) until the slip reverses past the 1 um/s margin of *slip zero*.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import casadi as ca
import numpy as np

from dctctrl.assembly import Model
from dctctrl.components import LashedSynchronizer
from dctctrl.params import PowertrainParams, flat
from dctctrl.powertrain import STAGE_PARAMETERS, STAGES, VARIANTS, build

#: The stage a run starts in and the one that ends it (full engagement, lock-up).
INITIAL_STAGE, FINAL_STAGE = "free_fly_1", "engaged"

#: Stages that may take no time: the cone can lock and the ring leave its lugs at once.
INSTANTANEOUS = frozenset({"cone_lock", "ring_unblocking", "unblocking_slip", "blocking"})

#: Slip margin of *slip zero* at the cone radius [m/s]: a cone that breaks loose starts
#: sliding from zero slip, and this keeps that start from reading as the next crossing.
SLIP_MARGIN = 1e-6
#: Margin of *ring back on lugs* [rad]: back on the lugs exactly at the lug position,
#: so that leaving them again is a fresh crossing.
LUG_MARGIN = 1e-7

#: Output signals besides the body speeds and angles, with their units.
SIGNAL_UNITS = {
    "p_L": "Pa", "valve_opening": "-", "p_A": "Pa", "p_B": "Pa", "x_sleeve": "m", "v_sleeve": "m/s",
    "F_piston": "N", "F_axial": "N", "T_cone": "N m", "slip": "rad/s", "slip_sensed": "rad/s", "T_dog": "N m", "film": "m",
}


@dataclass(frozen=True)
class Guard:
    """A switching condition: ``expr(x, u, p)`` decreases through zero at the event into ``target``."""

    name: str
    target: str
    expr: ca.SX


@dataclass(frozen=True)
class Edge:
    """A transition ``source --guard--> target``.

    Attributes
    ----------
    reset : casadi.Function
        ``(x, u, p) -> p_next``: the parameter vector of ``target``, with the stage
        parameters set from the source state ``x`` at the event.
    transfer : casadi.Function
        ``(x, p, p_next) -> x_next``: the target's state (momentum-conserving).
    """

    source: str
    guard: str
    target: str
    reset: ca.Function
    transfer: ca.Function


class Stage:
    """One stage of the engagement: its model, guards and output signals.

    Attributes
    ----------
    name : str
    model : :class:`~dctctrl.assembly.Model`
        ``xdot = model.f(x, u, p)``.
    guards : tuple of :class:`Guard`
    g : casadi.Function
        ``(x, u, p) -> [g_1, ..., g_n]``, in ``guards`` order.
    output_names : list of str
    y : casadi.Function
        ``(x, u, p) -> outputs`` in ``output_names`` order (units: :attr:`output_units`).
    cone_torque : casadi.SX or None
        While the cone is stuck: the constraint torque the ring group exerts on the gear
        side [N m], in the model's symbols.
    instantaneous : bool
        Whether the stage may take no time.
    """

    def __init__(self, params: PowertrainParams, variant: str, name: str):
        self.name = name
        self.model = m = build(params, variant, f"stage:{name}")
        self.instantaneous = name in INSTANTANEOUS
        self._P = dict(zip(m.p_names, [m.p_sym[i] for i in range(len(m.p_names))]))
        self.cone_torque = self._stuck_cone_torque()
        self.guards = tuple(self._guards())
        x, u, p = m.x_sym, m.u_sym, m.p_sym
        self.g = ca.Function(f"g_{name}", [x, u, p], [ca.vertcat(ca.SX(0, 1), *[g.expr for g in self.guards])],
                             ["x", "u", "p"], ["g"])
        self.output_names, outputs = self._outputs()
        self.output_expr = ca.vertcat(*outputs)
        self.y = ca.Function(f"y_{name}", [x, u, p], [self.output_expr], ["x", "u", "p"], ["y"])

    @property
    def output_units(self) -> dict:
        units = {n: SIGNAL_UNITS.get(n, "rad/s" if n.startswith("omega_") else "rad") for n in self.output_names}
        return units | {"omega_sleeve": "m/s", "theta_sleeve": "m"}

    def component(self, name: str):
        """The stage model's component called ``name``, or ``None``."""
        return next((c for c in self.model.graph.components if c.name == name), None)

    # ----------------------------------------------------------------- pieces
    def _ring_group(self) -> list[str]:
        """The bodies rigidly tied to the ring, the hub ``S2`` left out."""
        m = self.model
        return [b for b in m.coordinates[m.coordinate_of("R2")[0]].members if b != "S2"]

    def _stuck_cone_torque(self):
        if self.name not in ("cone_lock", "ring_unblocking"):
            return None
        gear_side = [b for b in self._ring_group() if b != "R2"]
        return self.model.coupling_load(gear_side, "P2")

    def _guards(self) -> list[Guard]:
        s, P, name = self.model.state, self._P, self.name
        x = s.theta["sleeve"]
        ring_passed = Guard("ring passed", "free_fly_2",
                            P["synchronizer.ring_gap"] + P["synchronizer.ring_chamfer_length"] - x)
        # the ring has turned back to where the sleeve met its chamfer
        behind_lugs = P["stage.ring_side"] * (P["stage.ring_anchor"] - (s.theta["R2"] - s.theta["S2"]))
        back_on_lugs = LUG_MARGIN + behind_lugs
        slip_zero = (P["stage.cone_sign"] * (s.omega["P2"] - s.omega["R2"])
                     + SLIP_MARGIN / P["synchronizer.cone_radius"])
        if name == "free_fly_1":
            return [Guard("cone contact", "cone_wiping", P["synchronizer.ring_gap"] - x)]
        if name == "cone_wiping":
            return [Guard("film dry", "blocking", s.z["cone.film"] - P["synchronizer.film_dry"]),
                    Guard("slip zero", "cone_lock", slip_zero)]
        if name == "blocking":
            return [Guard("slip zero", "cone_lock", slip_zero)]
        if name == "unblocking_slip":
            return [ring_passed, Guard("slip zero", "ring_unblocking", slip_zero),
                    Guard("ring back on lugs", "blocking", back_on_lugs)]
        if name in ("cone_lock", "ring_unblocking"):
            limit = (P["synchronizer.mu_static"] * self.component("ring_chamfer").axial_force(s)
                     * P["synchronizer.cone_radius"] / ca.sin(P["synchronizer.cone_angle"]))
            loose = Guard("cone breaks loose", "blocking" if name == "cone_lock" else "unblocking_slip",
                          limit - ca.fabs(self.cone_torque))
            if name == "cone_lock":
                T_lug = self.model.coupling_load(self._ring_group(), "R2")  # lug torque on the ring
                # the lugs can only hold the ring back against the drag: it leaves when they would pull
                return [Guard("ring leaves lugs", "ring_unblocking", -P["stage.ring_side"] * T_lug), loose]
            return [ring_passed, loose, Guard("ring back on lugs", "cone_lock", back_on_lugs)]
        if name == "free_fly_2":
            return [Guard("dog contact", "dog_indexing", P["synchronizer.gear_gap"] - x)]
        if name == "dog_indexing":
            rest = (1 - P["synchronizer.dog_hit_fraction"]) * P["synchronizer.dog_chamfer_length"]
            return [Guard("gear trapped", "engaged", P["synchronizer.gear_gap"] + rest - x)]
        return []

    def _outputs(self) -> tuple[list[str], list]:
        m, s = self.model, self.model.state
        names, out = [], []

        def add(name, expr):
            names.append(name)
            out.append(ca.SX(expr) if not isinstance(expr, ca.SX) else expr)

        for b in m.body_names:
            add(f"omega_{b}", s.omega[b])
            add(f"theta_{b}", s.theta[b])
        add("p_L", s.u["p_L"])
        add("valve_opening", s.z["valve_apply.opening"])
        add("p_A", s.z["chamber_A.pressure"])
        add("p_B", s.z["chamber_B.pressure"])
        add("x_sleeve", s.theta["sleeve"])
        add("v_sleeve", s.omega["sleeve"])
        add("F_piston", self.component("piston").pressure_force(s))
        chamfer = self.component("ring_chamfer") or self.component("dog_chamfer")
        add("F_axial", chamfer.axial_force(s) if chamfer else 0.0)
        cone = self.component("cone")
        # cone torque on the ring: the friction law while it slides, the constraint torque while stuck
        add("T_cone", cone.torque(s)[0] if cone is not None else -self.cone_torque)
        add("slip", s.omega["P2"] - s.omega["S2"])
        # what the speed sensors see (input shaft 2 at G2, output shaft 2 at FD2): the slip through the shaft
        # twists, magnitude only; it stands in for the true slip in an event-scheduled command
        add("slip_sensed", ca.fabs(s.omega["G2"] / self._P["gear2.ratio"] - s.omega["FD2"]))
        teeth = self.component("sync2")
        if teeth is None:
            add("T_dog", 0.0)
        elif isinstance(teeth, LashedSynchronizer):
            add("T_dog", teeth.loads(s)["S2"])
        else:
            # rigid dog teeth: the hub S2 carries two constraints (teeth, ring lugs); the lug part is
            # minus the constraint load on the ring, whose only constraint is the lugs
            add("T_dog", m.constraint_load["S2"] + m.constraint_load["R2"])
        add("film", s.z["cone.film"] if "cone.film" in s.z else 0.0)
        return names, out


#: Start values of internal states that a stage adds (parameter name, or a number).
INTERNAL_DEFAULTS = {"cone.film": "synchronizer.film_contact"}


class StageTable:
    """Every stage of one parameter set and variant, and the edges between them.

    Parameters
    ----------
    params : PowertrainParams
    variant : {"no-backlash", "backlash"}

    Attributes
    ----------
    stages : dict
        name -> :class:`Stage`, in :data:`dctctrl.powertrain.STAGES` order.
    edges : dict
        ``(stage, guard name) -> Edge``.
    p_names : list of str
        The parameter vector every stage function takes.
    """

    initial, final = INITIAL_STAGE, FINAL_STAGE

    def __init__(self, params: PowertrainParams, variant: str = "no-backlash"):
        if variant not in VARIANTS:
            raise ValueError(f"variant must be one of {', '.join(VARIANTS)}, got {variant!r}")
        self.params, self.variant = params, variant
        self.stages = {n: Stage(params, variant, n) for n in STAGES}
        first = self.stages[INITIAL_STAGE].model
        self.p_names, self._p0 = list(first.p_names), first.p0.copy()
        transfers = {}
        self.edges = {}
        for st in self.stages.values():
            for g in st.guards:
                key = (st.name, g.target)
                if key not in transfers:
                    transfers[key] = self._transfer(st.model, self.stages[g.target].model)
                self.edges[(st.name, g.name)] = Edge(st.name, g.name, g.target, self._reset(st, g), transfers[key])

    def for_params(self, params: PowertrainParams) -> StageTable:
        """This table for another parameter set of the same structure: the same stages, edges and
        functions (they take the parameters as symbols), ``params``' nominal parameter vector."""
        other = copy.copy(self)
        other.params, other._p0 = params, self.vector_of(params)
        return other

    def parameters(self, values: dict | None = None, base: np.ndarray | None = None) -> np.ndarray:
        """The parameter vector ``base`` (default: the nominal one) with the entries ``values``
        (``"section.field" -> value``) set."""
        p = (self._p0 if base is None else np.asarray(base, float)).copy()
        for name, v in (values or {}).items():
            p[self.p_names.index(name)] = v
        return p

    def vector_of(self, params: PowertrainParams) -> np.ndarray:
        """The parameter vector of another parameter set of the same structure (stage parameters at rest)."""
        values = {**flat(params), **STAGE_PARAMETERS}
        return np.array([values[n] for n in self.p_names], dtype=float)

    def initial_parameters(self, chamfer: int, base: np.ndarray | None = None) -> np.ndarray:
        """The parameter vector at the start of a run with chamfer alignment ``chamfer`` (+1 or -1)."""
        return self.parameters({**STAGE_PARAMETERS, "stage.dog_side": float(chamfer)}, base)

    def edge(self, stage: str, guard_index: int) -> Edge:
        """The edge that guard number ``guard_index`` of ``stage`` fires."""
        return self.edges[(stage, self.stages[stage].guards[guard_index].name)]

    # ------------------------------------------------------------ transitions
    def _reset(self, st: Stage, guard: Guard) -> ca.Function:
        """``(x, u, p) -> p_next``, evaluated through the model's own functions (same rounding as they)."""
        m = st.model
        x, u, p = ca.MX.sym("x", m.nx), ca.MX.sym("u", m.nu), ca.MX.sym("p", len(self.p_names))
        theta, omega = m.body_motion(x, p)
        th = {b: theta[i] for i, b in enumerate(m.body_names)}
        om = {b: omega[i] for i, b in enumerate(m.body_names)}
        index = {n: i for i, n in enumerate(self.p_names)}
        values = {}
        src, dst = st.name, guard.target
        if dst == "cone_wiping":
            slip_sign = ca.if_else(om["P2"] - om["R2"] < 0, -1.0, 1.0)  # sign of the slip, 1 if exactly 0
            values = {"stage.ring_anchor": th["R2"] - th["S2"], "stage.cone_sign": slip_sign,
                      "stage.ring_side": slip_sign}
        elif dst in ("cone_lock", "ring_unblocking") and src in ("blocking", "cone_wiping", "unblocking_slip"):
            values = {"stage.cone_offset": th["R2"] - th["P2"]}
            if dst == "cone_lock":
                values["stage.ring_offset"] = th["R2"] - th["S2"]
        elif dst == "cone_lock" and src == "ring_unblocking":
            values = {"stage.cone_offset": th["R2"] - th["P2"], "stage.ring_offset": p[index["stage.ring_anchor"]]}
        elif guard.name == "cone breaks loose":
            # the cone slides the way the other torques on the gear push it
            torque = ca.Function("T", [m.x_sym, m.u_sym, m.p_sym], [st.cone_torque])(x, u, p)
            values = {"stage.cone_sign": -ca.if_else(torque < 0, -1.0, 1.0), "stage.ring_offset": th["R2"] - th["S2"]}
        elif dst == "blocking" and src == "unblocking_slip":
            values = {"stage.ring_offset": p[index["stage.ring_anchor"]]}
        elif dst == "free_fly_2":
            values = {"stage.ring_offset": th["R2"] - th["S2"]}
        elif dst == "dog_indexing":
            values = {"stage.dog_anchor": th["P2"] - th["S2"]}
        elif dst == "engaged":
            values = {"stage.gear_offset": th["P2"] - th["S2"]}
        entries = [values.get(n, p[i]) for i, n in enumerate(self.p_names)]
        return ca.Function(f"reset_{src}_{dst}", [x, u, p], [ca.vertcat(*entries)], ["x", "u", "p"], ["p_next"])

    def _transfer(self, old: Model, new: Model) -> ca.Function:
        """``(x, p, p_next) -> x_next``: positions kept, each new coordinate's momentum conserved."""
        x, p, p_next = ca.MX.sym("x", old.nx), ca.MX.sym("p", len(self.p_names)), ca.MX.sym("p_next", len(self.p_names))
        theta, omega = old.body_motion(x, p)
        th = {b: theta[i] for i, b in enumerate(old.body_names)}
        om = {b: omega[i] for i, b in enumerate(old.body_names)}
        inertia, ratio = new.body_inertia(p_next), new.body_ratio(p_next)
        J = {b: inertia[i] for i, b in enumerate(new.body_names)}
        s = {b: ratio[i] for i, b in enumerate(new.body_names)}
        positions, speeds = [], []
        for c in new.coordinates:
            positions.append(th[c.name])  # the root body's position (ratio 1, offset 0)
            members = list(c.members)
            # summed in member order, each product as (J s) om and (J s) s: the rounding of the
            # speeds does not depend on how the expression was written
            b0 = members[0]
            momentum, mass = J[b0] * s[b0] * om[b0], J[b0] * s[b0] * s[b0]
            for b in members[1:]:
                momentum, mass = momentum + J[b] * s[b] * om[b], mass + J[b] * s[b] * s[b]
            speeds.append(momentum / mass)
        carried = {z.name: x[2 * len(old.coordinates) + k] for k, z in enumerate(old.internal)}
        index = {n: i for i, n in enumerate(self.p_names)}

        def start(name):
            d = INTERNAL_DEFAULTS.get(name, 0.0)
            return p_next[index[d]] if isinstance(d, str) else ca.MX(d)

        internal = [carried[z.name] if z.name in carried else start(z.name) for z in new.internal]
        return ca.Function(f"transfer_{old.graph.name}_{new.nx}", [x, p, p_next],
                           [ca.vertcat(*positions, *speeds, *internal)], ["x", "p", "p_next"], ["x_next"])
