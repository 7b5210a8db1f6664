"""dctctrl: synchronizer control design for dual clutch transmission powertrains.

Data flow: TOML -> :mod:`dctctrl.params` -> :mod:`dctctrl.powertrain` (the
component graph) -> :mod:`dctctrl.assembly` (CasADi ``f(x, u, p)``) ->
:mod:`dctctrl.linear` (modes, Bode) and :mod:`dctctrl.calibrate`.
"""

from dctctrl.params import load, reference
from dctctrl.powertrain import build

__all__ = ["build", "load", "reference"]
__version__ = "0.1.0"
