"""Translational elements: bearing masses and supports, the sleeve detent and end stop."""

from __future__ import annotations

import casadi as ca

from dctctrl.components.base import Body, Component, unilateral_contact


class Mass(Component):
    """A translating mass ``m`` [kg] (a shaft at its bearing, along the line of action)."""

    def __init__(self, name: str, m):
        super().__init__(name)
        self.m = m

    def bodies(self):
        return [Body(self.name, self.m, kind="translational")]


class Bearing(Component):
    """Bearing support: spring ``k`` [N/m] and damper ``c`` [N s/m] from a mass to the housing.

    Force on the mass ``-k*x - c*v``: a restoring, dissipative support (the paper's
    eqs. 20-23 print it with the wrong sign).
    """

    def __init__(self, name: str, body: str, k, c, group: str | None = None):
        super().__init__(name, group)
        self.body, self.k, self.c = body, k, c

    def flanges(self):
        return [self.body]

    def loads(self, s):
        return {self.body: -self.k * s.theta[self.body] - self.c * s.omega[self.body]}

    def potential(self, s):
        return 0.5 * self.k * s.theta[self.body] ** 2

    def dissipation(self, s):
        return self.c * s.omega[self.body] ** 2


class Detent(Component):
    """Detent holding the sleeve in neutral: spring ``k`` [N/m] whose ball drops out after ``travel`` [m].

    Force on the sleeve ``-k*x*(1 - x/travel)`` for ``0 <= x <= travel``, ``-k*x``
    for ``x < 0`` and 0 beyond ``travel``; potential ``k*(x^2/2 - x^3/(3*travel))``.
    Force and potential are continuous.
    """

    def __init__(self, name, body, k, travel):
        super().__init__(name)
        self.body, self.k, self.L = body, k, travel

    def flanges(self):
        return [self.body]

    def loads(self, s):
        x = s.theta[self.body]
        xi = ca.fmin(ca.fmax(x, 0), self.L)
        return {self.body: ca.if_else(x < 0, -self.k * x, -self.k * xi * (1 - xi / self.L))}

    def potential(self, s):
        x = s.theta[self.body]
        xi = ca.fmin(ca.fmax(x, 0), self.L)
        return ca.if_else(x < 0, 0.5 * self.k * x**2, self.k * (xi**2 / 2 - xi**3 / (3 * self.L)))


class EndStop(Component):
    """End stop of the sleeve at ``position`` [m]: one-sided contact ``k`` [N/m], ``c`` [N s/m]."""

    def __init__(self, name, body, position, k, c):
        super().__init__(name)
        self.body, self.position, self.k, self.c = body, position, k, c

    def flanges(self):
        return [self.body]

    def _contact(self, s):
        return unilateral_contact(s.theta[self.body] - self.position, s.omega[self.body], self.k, self.c)

    def loads(self, s):
        return {self.body: -self._contact(s)[0]}

    def potential(self, s):
        return self._contact(s)[1]

    def dissipation(self, s):
        return self._contact(s)[2]
