"""Rotational elements: inertia, shaft (spring + damper), viscous loss to ground."""

from __future__ import annotations

from dctctrl.components.base import Body, Component, State, TwoFlange


class Inertia(Component):
    """A rigid rotating body of polar inertia ``J`` [kg m^2]."""

    def __init__(self, name: str, J):
        super().__init__(name)
        self.J = J

    def bodies(self):
        return [Body(self.name, self.J)]


class Shaft(TwoFlange):
    """Torsional spring ``k`` [N m/rad] with parallel damper ``c`` [N m s/rad] from ``a`` to ``b``.

    Twist ``phi = theta_b - theta_a``; torque ``tau = k*phi + c*dphi/dt`` acts
    ``+tau`` on ``a`` and ``-tau`` on ``b``.
    """

    def __init__(self, name: str, a: str, b: str, k, c, group: str | None = None):
        super().__init__(name, a, b, group)
        self.k, self.c = k, c

    def _twist(self, s: State):
        return s.theta[self.b] - s.theta[self.a], s.omega[self.b] - s.omega[self.a]

    def loads(self, s):
        phi, dphi = self._twist(s)
        tau = self.k * phi + self.c * dphi
        return {self.a: tau, self.b: -tau}

    def potential(self, s):
        return 0.5 * self.k * self._twist(s)[0] ** 2

    def dissipation(self, s):
        return self.c * self._twist(s)[1] ** 2


class LossToGround(Component):
    """Viscous loss ``c`` [N m s/rad] from a body to the housing: torque ``-c*omega``."""

    def __init__(self, name: str, body: str, c, group: str | None = None):
        super().__init__(name, group)
        self.body, self.c = body, c

    def flanges(self):
        return [self.body]

    def loads(self, s):
        return {self.body: -self.c * s.omega[self.body]}

    def dissipation(self, s):
        return self.c * s.omega[self.body] ** 2
