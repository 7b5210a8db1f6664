"""Translational elements: a bearing mass and its radial support to the housing."""

from __future__ import annotations

from dctctrl.components.base import Body, Component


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
