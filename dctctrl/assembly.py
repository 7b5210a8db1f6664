"""The one assembly routine: a graph of components -> CasADi ODE ``xdot = f(x, u, p)``.

Rigid constraints (rigid gear pairs, locked clutches, locked synchronizers) merge
bodies into one generalized coordinate ``q``; each body then moves as
``theta_body = s_body * q`` with a kinematic ratio ``s_body``. The equations are
Lagrange's for that choice of coordinates::

    M_q * qddot = Q,   M_q = sum_b s_b^2 J_b,   Q = sum_b s_b * tau_b

where ``tau_b`` is the sum of the torques (forces) the components exert on body
``b``. ``M_q`` is diagonal because each body belongs to exactly one coordinate.
The state is ``x = [q; qdot]``.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import casadi as ca
import numpy as np

from dctctrl.components.base import Body, Component, State


@dataclass(frozen=True)
class Coordinate:
    """One generalized coordinate: a root body and the bodies rigidly tied to it.

    ``members`` maps body name -> kinematic ratio ``s`` (``theta_body = s*q``),
    evaluated at the nominal parameters.
    """

    name: str
    kind: str
    members: dict

    @property
    def unit(self) -> str:
        return "rad" if self.kind == "rotational" else "m"

    @property
    def rate_unit(self) -> str:
        return "rad/s" if self.kind == "rotational" else "m/s"


class Graph:
    """A powertrain described as components joined at named bodies.

    Parameters
    ----------
    name : str
        Model name, carried into results.
    """

    def __init__(self, name: str):
        self.name = name
        self.components: list[Component] = []

    def add(self, *components: Component) -> "Graph":
        names = {c.name for c in self.components}
        for c in components:
            if c.name in names:
                raise ValueError(f"duplicate component name {c.name!r}")
            names.add(c.name)
            self.components.append(c)
        return self


class Model:
    """An assembled powertrain: named states, inputs, parameters and CasADi functions.

    Attributes
    ----------
    f : casadi.Function
        ``f(x, u, p) -> xdot``.
    body_motion : casadi.Function
        ``(x, p) -> (theta, omega)`` of every body, in ``body_names`` order.
    body_inertia, body_ratio : casadi.Function
        ``p ->`` each body's inertia [kg m^2 or kg] and kinematic ratio ``s`` to its coordinate [-].
    energy : casadi.Function
        ``(x, u, p) -> (kinetic J, potential J, dissipation W, input power W)``.
    stored_power : casadi.Function
        ``(x, u, p) -> rate of storage not in the potential [W]`` (compressed oil).
    group_potential : casadi.Function
        ``(x, p) -> potential energy [J] of each component group in ``groups``.
    """

    def __init__(self, graph: Graph, p_sym: ca.SX, p_names: list[str], p0: np.ndarray, variant: str):
        self.name, self.variant, self.graph = graph.name, variant, graph
        self.p_names, self.p0 = list(p_names), np.asarray(p0, float)
        bodies = self._collect_bodies(graph)
        self.coordinates, ratio_expr, offset_expr, owner = self._merge(graph, bodies, p_sym)
        n = len(self.coordinates)
        q, qd = ca.SX.sym("q", n), ca.SX.sym("qd", n)

        signals = {}
        for comp in graph.components:
            for sig in comp.inputs():
                signals.setdefault(sig.name, sig)
        self.inputs = list(signals.values())
        u = ca.SX.sym("u", len(self.inputs))

        self.internal = [st for comp in graph.components for st in comp.states()]
        if len({st.name for st in self.internal}) != len(self.internal):
            raise ValueError("duplicate internal state names")
        z = ca.SX.sym("z", len(self.internal))
        self.body_names = list(bodies)
        theta = {b: ratio_expr[b] * q[owner[b]] + offset_expr[b] for b in bodies}
        omega = {b: ratio_expr[b] * qd[owner[b]] for b in bodies}
        s = State(theta, omega, {sig.name: u[i] for i, sig in enumerate(self.inputs)},
                  {st.name: z[i] for i, st in enumerate(self.internal)})
        self.state = s

        Q = [ca.SX(0) for _ in range(n)]
        body_load = {b: ca.SX(0) for b in bodies}
        for comp in graph.components:
            for body, load in comp.loads(s).items():
                if body not in bodies:
                    raise ValueError(f"component {comp.name!r} acts on unknown body {body!r}")
                Q[owner[body]] += ratio_expr[body] * load
                body_load[body] += load
        M = [ca.SX(0) for _ in range(n)]
        for b, body in bodies.items():
            M[owner[b]] += ratio_expr[b] ** 2 * body.inertia
        M, Q = ca.vertcat(*M), ca.vertcat(*Q)

        zdot = [ca.SX(0) for _ in self.internal]
        index = {st.name: i for i, st in enumerate(self.internal)}
        for comp in graph.components:
            for name, rate in comp.rates(s).items():
                zdot[index[name]] = rate
        x = ca.vertcat(q, qd, z)
        self.x_sym, self.u_sym, self.p_sym = x, u, p_sym
        self.xdot_expr = ca.vertcat(qd, Q / M, *zdot)
        qdd = Q / M
        # torque (force) the rigid constraints exert on each body: J*theta_ddot - sum of component loads
        self.constraint_load = {b: bodies[b].inertia * ratio_expr[b] * qdd[owner[b]] - body_load[b] for b in bodies}
        self._ratio_expr = ratio_expr
        self.f = ca.Function("f", [x, u, p_sym], [self.xdot_expr], ["x", "u", "p"], ["xdot"])
        self.mass = ca.Function("mass", [p_sym], [M], ["p"], ["M"])
        self.body_inertia = ca.Function("body_inertia", [p_sym], [ca.vertcat(*[b.inertia for b in bodies.values()])])
        # theta_body = ratio * q: the ratios as functions of the parameters (gear ratios are parameters)
        self.body_ratio = ca.Function("body_ratio", [p_sym], [ca.vertcat(*[ratio_expr[b] for b in bodies])])
        self.body_motion = ca.Function(
            "body_motion", [x, p_sym],
            [ca.vertcat(*theta.values()), ca.vertcat(*omega.values())], ["x", "p"], ["theta", "omega"],
        )
        kinetic = 0.5 * ca.dot(M, qd**2)
        potential = sum((c.potential(s) for c in graph.components), ca.SX(0))
        dissipation = sum((c.dissipation(s) for c in graph.components), ca.SX(0))
        power_in = sum((c.input_power(s) for c in graph.components), ca.SX(0))
        stored = sum((c.stored_power(s) for c in graph.components), ca.SX(0))
        self.energy = ca.Function(
            "energy", [x, u, p_sym], [kinetic, potential, dissipation, power_in],
            ["x", "u", "p"], ["kinetic", "potential", "dissipation", "input_power"],
        )
        self.stored_power = ca.Function("stored_power", [x, u, p_sym], [stored], ["x", "u", "p"], ["stored_power"])
        groups = defaultdict(lambda: ca.SX(0))
        for c in graph.components:
            pot = c.potential(s)
            if not (isinstance(pot, ca.SX) and pot.is_zero()):
                groups[c.group] += pot
        self.groups = list(groups)
        self.group_potential = ca.Function("group_potential", [x, p_sym], [ca.vertcat(*groups.values())])

    def coupling_load(self, side: list[str], ref: str) -> ca.SX:
        """Torque the rest of a rigid group exerts on the bodies ``side`` through the coupling cut off there.

        ``side`` must be the bodies of one coordinate on one side of a rigid
        coupling; the torque is referred to body ``ref`` (N m, or N for masses).
        """
        r = self._ratio_expr
        return sum((r[b] / r[ref] * self.constraint_load[b] for b in side), ca.SX(0))

    # ------------------------------------------------------------------ names
    @property
    def nx(self) -> int:
        return 2 * len(self.coordinates) + len(self.internal)

    @property
    def nu(self) -> int:
        return len(self.inputs)

    @property
    def state_names(self) -> list[str]:
        pos = [("theta_" if c.kind == "rotational" else "x_") + c.name for c in self.coordinates]
        vel = [("omega_" if c.kind == "rotational" else "v_") + c.name for c in self.coordinates]
        return pos + vel + [st.name for st in self.internal]

    @property
    def state_units(self) -> list[str]:
        return ([c.unit for c in self.coordinates] + [c.rate_unit for c in self.coordinates]
                + [st.unit for st in self.internal])

    @property
    def input_names(self) -> list[str]:
        return [s.name for s in self.inputs]

    def coordinate_of(self, body: str) -> tuple[int, float]:
        """Index of the coordinate that carries ``body`` and the body's ratio ``s``."""
        for i, c in enumerate(self.coordinates):
            if body in c.members:
                return i, c.members[body]
        raise KeyError(f"no body {body!r} in model {self.name!r}")

    def u0(self, **values: float) -> np.ndarray:
        """Input vector, zero except the named entries."""
        u = np.zeros(self.nu)
        for k, v in values.items():
            if k in self.input_names:
                u[self.input_names.index(k)] = v
        return u

    # -------------------------------------------------------------- assembly
    @staticmethod
    def _collect_bodies(graph: Graph) -> dict[str, Body]:
        bodies: dict[str, Body] = {}
        for comp in graph.components:
            for body in comp.bodies():
                if body.name in bodies:
                    raise ValueError(f"body {body.name!r} declared twice")
                bodies[body.name] = body
        return bodies

    def _merge(self, graph: Graph, bodies: dict[str, Body], p_sym: ca.SX):
        """Group bodies joined by rigid constraints; first-declared body is the root."""
        links = defaultdict(list)
        for comp in graph.components:
            for con in comp.constraints():
                for b in (con.a, con.b):
                    if b not in bodies:
                        raise ValueError(f"constraint of {comp.name!r} names unknown body {b!r}")
                # theta_a = r * theta_b + o  <=>  theta_b = theta_a / r - o / r
                r, o = ca.SX(con.ratio), ca.SX(con.offset)
                links[con.a].append((con.b, 1 / r, -o / r))
                links[con.b].append((con.a, r, o))
        coords, ratio_expr, offset_expr, owner = [], {}, {}, {}
        for root in bodies:
            if root in owner:
                continue
            idx = len(coords)
            ratio_expr[root], offset_expr[root], owner[root] = ca.SX(1), ca.SX(0), idx
            stack, members = [root], [root]
            while stack:
                a = stack.pop()
                for b, r, o in links[a]:
                    if b in owner:
                        continue  # a closed loop of rigid constraints is not used by any topology
                    if bodies[b].kind != bodies[a].kind:
                        raise ValueError(f"constraint joins {a!r} and {b!r} of different kinds")
                    # theta_b = r*theta_a + o = r*(s_a q + o_a) + o
                    ratio_expr[b], offset_expr[b], owner[b] = ratio_expr[a] * r, r * offset_expr[a] + o, idx
                    stack.append(b)
                    members.append(b)
            coords.append((root, bodies[root].kind, members))
        ratios = ca.Function("ratios", [p_sym], [ca.vertcat(*[ratio_expr[b] for b in bodies])])
        values = dict(zip(bodies, np.asarray(ratios(self.p0)).ravel()))
        coordinates = [Coordinate(r, k, {m: float(values[m]) for m in mem}) for r, k, mem in coords]
        return coordinates, ratio_expr, offset_expr, owner


def parameter_symbols(values: dict[str, float]) -> tuple[ca.SX, dict[str, ca.SX]]:
    """One CasADi symbol per named scalar parameter.

    Returns the parameter vector and a dict name -> its element.
    """
    p = ca.SX.sym("p", len(values))
    return p, {name: p[i] for i, name in enumerate(values)}

