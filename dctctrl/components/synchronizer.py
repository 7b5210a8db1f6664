"""Synchronizer coupling between a free gear and its hub/sleeve.

Three coupling types, chosen by the model variant:

* :class:`LockedSynchronizer` -- engaged, no lash: gear and hub are one body.
* :class:`LashedSynchronizer` -- engaged, dog teeth with angular lash and contact
  stiffness (the paper's eq. 25, with a continuous dead-zone force).
* :class:`OpenSynchronizer` -- slipping: gear and hub are separate bodies joined
  only by the synchronizer torque, an external input for now.
"""

from __future__ import annotations

import casadi as ca

from dctctrl.components.base import (Component, InternalState, RigidCoupling, Signal, TwoFlange, contact_force,
                                    unilateral_contact)


class LockedSynchronizer(RigidCoupling):
    """Engaged synchronizer without lash: ``theta_gear = theta_hub``."""

    def __init__(self, name: str, gear: str, hub: str):
        super().__init__(name, gear, hub, 1.0)


class LashedSynchronizer(TwoFlange):
    """Engaged dog teeth with total angular lash ``lash`` [rad].

    Relative angle ``delta = theta_gear - theta_hub - offset``; torque from the
    dead-zone contact law with stiffness ``k`` [N m/rad] and damping ``c``
    [N m s/rad]; ``-T`` on the gear, ``+T`` on the hub. ``offset`` [rad] is the
    relative angle at the centre of the lash (where the sleeve trapped the gear).
    """

    def __init__(self, name, gear, hub, k, c, lash, group=None, offset=0.0):
        super().__init__(name, gear, hub, group)
        self.k, self.c, self.lash, self.offset = k, c, lash, offset

    def deflection(self, s):
        """Relative angle from the centre of the lash [rad] and its rate [rad/s]."""
        return s.theta[self.a] - s.theta[self.b] - self.offset, s.omega[self.a] - s.omega[self.b]

    def _contact(self, s):
        return contact_force(*self.deflection(s), self.k, self.c, self.lash)

    def loads(self, s):
        T = self._contact(s)[0]
        return {self.a: -T, self.b: T}

    def potential(self, s):
        return self._contact(s)[1]

    def dissipation(self, s):
        return self._contact(s)[2]


class OpenSynchronizer(TwoFlange):
    """Slipping synchronizer: the input torque ``T_sync`` [N m] acts ``-T`` on the gear, ``+T`` on the hub."""

    def __init__(self, name, gear, hub, input_name="T_sync"):
        super().__init__(name, gear, hub)
        self.input_name = input_name

    def inputs(self):
        return [Signal(self.input_name, "N m", "synchronizer torque, gear to hub")]

    def loads(self, s):
        T = s.u[self.input_name]
        return {self.a: -T, self.b: T}

    def input_power(self, s):
        return s.u[self.input_name] * (s.omega[self.b] - s.omega[self.a])


class ChamferContact(Component):
    """Sleeve tooth on a chamfer face: the contact that blocks, unblocks and indexes.

    In the plane of sleeve travel ``x`` [m] and tangential offset
    ``u = R*((theta_part - theta_hub) - anchor)`` [m] of the chamfered part
    relative to the sleeve (which turns with the hub), the face passes through
    ``(u=0, x=x_face)`` at chamfer angle ``beta``; ``side`` (+1/-1) says which way
    the face leans. Penetration normal to the face::

        d = ((x - x_face) + side*u*cot(beta)) * sin(beta)

    The normal force ``F_n`` is a one-sided penalty contact (``k``, ``c``); friction
    ``mu*F_n`` opposes sliding along the face (built up over ``v_ref`` [m/s]). The
    generalized forces follow from the gradient of ``d`` and of the sliding
    coordinate, so a frictionless contact turns an axial force ``F`` into the
    index torque ``F*R*cot(beta)`` of the paper's eq. 32, and with friction into
    ``F*R*(1 - mu*tan(beta))/(mu + tan(beta))``.

    Parameters
    ----------
    sleeve : translating body;  part, hub : rotating bodies (the part may be the
    ring or the gear);  radius : m;  beta : rad;  mu : -;  k : N/m;  c : N s/m;
    v_ref : m/s;  x_face : m;  anchor : rad;  side : +1 or -1.
    """

    def __init__(self, name, sleeve, part, hub, radius, beta, mu, k, c, v_ref, x_face, anchor, side):
        super().__init__(name)
        self.sleeve, self.part, self.hub = sleeve, part, hub
        self.R, self.beta, self.mu, self.k, self.c, self.v_ref = radius, beta, mu, k, c, v_ref
        self.x_face, self.anchor, self.side = x_face, anchor, side

    def flanges(self):
        return [self.sleeve, self.part, self.hub]

    def _kinematics(self, s):
        sb, cb = ca.sin(self.beta), ca.cos(self.beta)
        x, v = s.theta[self.sleeve], s.omega[self.sleeve]
        u = self.R * ((s.theta[self.part] - s.theta[self.hub]) - self.anchor)
        du = self.R * (s.omega[self.part] - s.omega[self.hub])
        d = ((x - self.x_face) + self.side * u * cb / sb) * sb
        dd = v * sb + self.side * du * cb
        slide = self.side * cb * v - sb * du  # rate along the face
        return sb, cb, d, dd, slide

    def _forces(self, s):
        sb, cb, d, dd, slide = self._kinematics(s)
        Fn, V, D = unilateral_contact(d, dd, self.k, self.c)
        fr = self.mu * Fn * ca.tanh(slide / self.v_ref)
        # generalized forces on (x, u): -Fn*grad(d) - fr*grad(slide)
        Fx = -Fn * sb - fr * self.side * cb
        Fu = -Fn * self.side * cb + fr * sb
        return Fx, Fu, V, D + fr * slide

    def axial_force(self, s):
        """Axial force the sleeve exerts on the chamfered part [N] (>= 0)."""
        return -self._forces(s)[0]

    def loads(self, s):
        Fx, Fu, _, _ = self._forces(s)
        return {self.sleeve: Fx, self.part: self.R * Fu, self.hub: -self.R * Fu}

    def potential(self, s):
        return self._forces(s)[2]

    def dissipation(self, s):
        return self._forces(s)[3]


class ConeClutch(TwoFlange):
    """Cone friction between the blocker ring and the gear (the paper's eq. 29).

    Slip ``w = omega_gear - omega_ring`` [rad/s]; torque on the ring ``+T``, on the
    gear ``-T``. Modes:

    * ``"open"`` -- oil drag across the open gap ``h_free``: ``T = 4*pi*mu_oil*R^3*b*w/h``;
    * ``"wiping"`` -- the same with the film thickness ``h`` a state, squeezed out by
      the normal load: ``dh/dt = -F_n*h^3/(mu_oil*2*pi*R*b^3)`` with
      ``F_n = F_axial/sin(alpha)``, until ``h`` reaches the dry value;
    * ``"dry"`` -- ``T = mu_c*F_axial*R/sin(alpha)*sign`` with the slip sign fixed
      for the stage (the slip never crosses zero within it: that is the lock event).

    ``axial_force`` is a callable ``State -> F_axial [N]`` (the ring chamfer contact).
    A locked cone is not this component but a rigid coupling; see
    :func:`cone_static_limit` for its stick test.
    """

    def __init__(self, name, ring, gear, mode, radius, angle, width, mu, oil_viscosity, film_free, axial_force=None,
                 slip_sign=1.0):
        super().__init__(name, ring, gear)
        self.mode, self.R, self.alpha, self.width, self.mu = mode, radius, angle, width, mu
        self.eta, self.h_free, self.axial_force, self.slip_sign = oil_viscosity, film_free, axial_force, slip_sign
        self.film = f"{name}.film"

    def states(self):
        return [InternalState(self.film, "m", "oil film thickness in the cone")]

    def rates(self, s):
        if self.mode != "wiping":
            return {self.film: ca.SX(0)}
        h = s.z[self.film]
        Fn = self.axial_force(s) / ca.sin(self.alpha)
        return {self.film: -Fn * h**3 / (self.eta * 2 * ca.pi * self.R * self.width**3)}

    def torque(self, s):
        w = s.omega[self.b] - s.omega[self.a]
        if self.mode == "dry":
            return self.mu * self.axial_force(s) * self.R / ca.sin(self.alpha) * self.slip_sign, w
        h = s.z[self.film] if self.mode == "wiping" else self.h_free
        return 4 * ca.pi * self.eta * self.R**3 * self.width * w / h, w

    def loads(self, s):
        T = self.torque(s)[0]
        return {self.a: T, self.b: -T}

    def dissipation(self, s):
        T, w = self.torque(s)
        return T * w
