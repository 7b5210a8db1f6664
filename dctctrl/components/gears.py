"""Gear pairs: rigid ratio, or a compliant mesh with backlash and bearing DOFs."""

from __future__ import annotations

from dctctrl.components.base import Component, RigidCoupling, contact_force


class RigidGearPair(RigidCoupling):
    """Rigid mesh: ``theta_gear = ratio * theta_pinion`` (ratio = r_pinion / r_gear).

    A constraint, not a force element: the assembly merges both bodies into one
    coordinate, so the pair transmits power without loss or storage.
    """

    def __init__(self, name: str, gear: str, pinion: str, ratio):
        super().__init__(name, gear, pinion, ratio)


class CompliantGearPair(Component):
    """Mesh spring along the line of action with backlash, damping and bearing DOFs.

    Mesh deflection along the line of action [m]::

        delta = r_gear*theta_gear + x_gear - r_pinion*theta_pinion - y_pinion

    with ``r_pinion = ratio * r_gear``. The mesh force ``F`` [N] is the dead-zone
    contact law of :func:`~dctctrl.components.base.contact_force` (zero while
    ``|delta| < lash/2``, ``k*(delta - sign(delta)*lash/2) + c*d(delta)/dt`` in
    contact). It acts with opposite signs on the two sides:
    ``-r_gear*F`` on the gear, ``+r_pinion*F`` on the pinion, ``-F`` on the gear
    bearing mass and ``+F`` on the pinion bearing mass.

    Parameters
    ----------
    gear, pinion : str
        Rotating bodies on the input and output shaft.
    gear_bearing, pinion_bearing : str or None
        Translating bodies (bearing DOFs) of the two shafts; ``None`` pins that side.
    r_gear : m;  ratio : -;  k : N/m;  c : N s/m;  lash : m (total).
    """

    def __init__(self, name, gear, pinion, r_gear, ratio, k, c, lash, gear_bearing=None, pinion_bearing=None,
                 group=None):
        super().__init__(name, group)
        self.gear, self.pinion = gear, pinion
        self.gear_bearing, self.pinion_bearing = gear_bearing, pinion_bearing
        self.r_gear, self.r_pinion = r_gear, ratio * r_gear
        self.k, self.c, self.lash = k, c, lash

    def flanges(self):
        return [b for b in (self.gear, self.pinion, self.gear_bearing, self.pinion_bearing) if b]

    def bearing_radii(self):
        """``(bearing body, gear body, radius)``: a displacement x moves the mesh like an angle x/radius."""
        pairs = ((self.gear_bearing, self.gear, self.r_gear), (self.pinion_bearing, self.pinion, self.r_pinion))
        return [p for p in pairs if p[0]]

    def deflection(self, s):
        """Mesh deflection along the line of action [m] and its rate [m/s]."""
        d = self.r_gear * s.theta[self.gear] - self.r_pinion * s.theta[self.pinion]
        dd = self.r_gear * s.omega[self.gear] - self.r_pinion * s.omega[self.pinion]
        if self.gear_bearing:
            d, dd = d + s.theta[self.gear_bearing], dd + s.omega[self.gear_bearing]
        if self.pinion_bearing:
            d, dd = d - s.theta[self.pinion_bearing], dd - s.omega[self.pinion_bearing]
        return d, dd

    def _contact(self, s):
        return contact_force(*self.deflection(s), self.k, self.c, self.lash)

    def loads(self, s):
        F = self._contact(s)[0]
        out = {self.gear: -self.r_gear * F, self.pinion: self.r_pinion * F}
        if self.gear_bearing:
            out[self.gear_bearing] = -F
        if self.pinion_bearing:
            out[self.pinion_bearing] = F
        return out

    def potential(self, s):
        return self._contact(s)[1]

    def dissipation(self, s):
        return self._contact(s)[2]
