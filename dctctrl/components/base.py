"""The component interface that the assembly relies on.

A component may

* declare bodies (inertias or translating masses) -- :meth:`Component.bodies`;
* impose rigid kinematic constraints ``theta_a = ratio * theta_b + offset`` --
  :meth:`Component.constraints`;
* carry internal (non-mechanical) states such as chamber pressures, with their
  own rate equations -- :meth:`Component.states`, :meth:`Component.rates`;
* exert torques/forces on bodies -- :meth:`Component.loads`;
* read named external inputs -- :meth:`Component.inputs`;
* report its energy flows -- :meth:`potential`, :meth:`dissipation`,
  :meth:`input_power`, and :meth:`stored_power` for storage that is not a
  function of the state alone (compressed oil in a chamber of varying volume).

All expressions are CasADi ``SX``; parameters arrive already as symbols.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca


@dataclass(frozen=True)
class Body:
    """A lumped inertia (``kind="rotational"``, J in kg m^2) or mass (``"translational"``, kg)."""

    name: str
    inertia: ca.SX
    kind: str = "rotational"


@dataclass(frozen=True)
class Constraint:
    """Rigid kinematic coupling ``theta_a = ratio * theta_b + offset``.

    ``ratio`` is dimensionless; ``offset`` [rad or m] is the relative position at
    which a coupling closed (a synchronizer locking after slipping).
    """

    a: str
    b: str
    ratio: ca.SX | float = 1.0
    offset: ca.SX | float = 0.0


@dataclass(frozen=True)
class InternalState:
    """A non-mechanical state of a component, e.g. a chamber pressure."""

    name: str
    unit: str
    description: str


@dataclass(frozen=True)
class Signal:
    """A named external input with its unit."""

    name: str
    unit: str
    description: str


@dataclass
class State:
    """Body positions/speeds and inputs as seen by the components."""

    theta: dict[str, ca.SX]
    omega: dict[str, ca.SX]
    u: dict[str, ca.SX] = field(default_factory=dict)
    z: dict[str, ca.SX] = field(default_factory=dict)  # internal states by name


class Component:
    """Base class: a named element joined to bodies.

    Parameters
    ----------
    name : str
        Unique component name.
    group : str, optional
        Label used to attribute modal strain energy ("propshaft", "tyres", ...).
        Defaults to ``name``.
    """

    def __init__(self, name: str, group: str | None = None):
        self.name = name
        self.group = group or name

    def bodies(self) -> list[Body]:
        return []

    def constraints(self) -> list[Constraint]:
        return []

    def inputs(self) -> list[Signal]:
        return []

    def states(self) -> list[InternalState]:
        """Internal states this component owns (names must be unique in a graph)."""
        return []

    def rates(self, s: State) -> dict:
        """Time derivative of each internal state."""
        return {}

    def flanges(self) -> list[str]:
        """Names of the bodies this component exerts loads on."""
        return []

    def loads(self, s: State) -> dict[str, ca.SX]:
        """Torque [N m] or force [N] exerted on each touched body."""
        return {}

    def potential(self, s: State) -> ca.SX:
        """Stored elastic energy [J]."""
        return ca.SX(0)

    def dissipation(self, s: State) -> ca.SX:
        """Power turned into heat [W], never negative."""
        return ca.SX(0)

    def input_power(self, s: State) -> ca.SX:
        """Power delivered by external sources (engine, load, actuators) [W]."""
        return ca.SX(0)

    def stored_power(self, s: State) -> ca.SX:
        """Rate of storage not captured by :meth:`potential` [W] (integrated by the audit)."""
        return ca.SX(0)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


class RigidCoupling(Component):
    """A rigid kinematic coupling ``theta_a = ratio * theta_b + offset`` (no loss, no storage)."""

    def __init__(self, name: str, a: str, b: str, ratio=1.0, offset=0.0):
        super().__init__(name)
        self.a, self.b, self.ratio, self.offset = a, b, ratio, offset

    def constraints(self):
        return [Constraint(self.a, self.b, self.ratio, self.offset)]


class TwoFlange(Component):
    """A component acting between body ``a`` and body ``b``."""

    def __init__(self, name: str, a: str, b: str, group: str | None = None):
        super().__init__(name, group)
        self.a, self.b = a, b

    def flanges(self) -> list[str]:
        return [self.a, self.b]


def contact_force(delta, ddelta, k, c, lash):
    """Spring-damper with a dead zone of total width ``lash`` that can push but never pull.

    Parameters
    ----------
    delta, ddelta : SX
        Relative displacement and its rate (m and m/s, or rad and rad/s).
    k, c : SX
        Contact stiffness and damping (N/m, N s/m, or the rotational units).
    lash : SX
        Total free play; contact is closed for ``|delta| >= lash/2``.

    Returns
    -------
    force, potential, dissipation : SX
        Contact force acting to reduce ``delta``; stored energy ``k*pen^2/2``;
        dissipated power ``damping*ddelta`` (never negative).

    Notes
    -----
    Penetration ``pen = delta -+ lash/2`` beyond the dead zone, 0 inside. The
    damping force ``c*ddelta`` is clipped at ``-k*pen`` so that the contact force
    never changes sign against the penetration (a separating contact does not
    stick), as in the Modelica Standard Library's ElastoBacklash; without lash it
    is a plain spring-damper, as there. The spring part
    is continuous at the contact boundary; the damping acts only in contact.
    """
    half = lash / 2
    closing, opening = delta >= half, delta <= -half
    pen = ca.if_else(closing, delta - half, ca.if_else(opening, delta + half, 0))
    # clip only with strict penetration: at the boundary itself the contact then
    # linearises as the plain spring-damper (the lash-free linearisation relies on it)
    clipped = ca.if_else(pen > 0, ca.fmax(c * ddelta, -k * pen),
                         ca.if_else(pen < 0, ca.fmin(c * ddelta, -k * pen),
                                    ca.if_else(closing + opening, c * ddelta, 0)))
    damping = ca.if_else(half > 0, clipped, c * ddelta)  # no lash: a plain spring-damper
    return k * pen + damping, 0.5 * k * pen**2, damping * ddelta


def unilateral_contact(pen, dpen, k, c):
    """One-sided penalty contact: pushes with ``k*pen + c*dpen`` while ``pen > 0``, never pulls.

    Returns ``(force, potential, dissipation)`` like :func:`contact_force`; ``pen``
    [m or rad] is the penetration, positive in contact.
    """
    closed = pen > 0
    depth = ca.fmax(pen, 0)
    damping = ca.if_else(closed, ca.fmax(c * dpen, -k * depth), 0)
    return k * depth + damping, 0.5 * k * depth**2, damping * dpen
