"""Shared fixtures: the reference parameter set and the assembled model variants.

Nothing here hard-codes a value of ``models/reference.toml``: the reference set is
recalibrated from time to time, so every expectation is derived from the loaded
parameters or from physics.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # plain `pytest` (not `python -m pytest`) from anywhere
    sys.path.insert(0, str(ROOT))

import dctctrl  # noqa: E402
from dctctrl import linear  # noqa: E402
from dctctrl.powertrain import VARIANTS  # noqa: E402

REFERENCE_TOML = ROOT / "models" / "reference.toml"


@pytest.fixture(scope="session")
def params():
    """The reference parameter set, loaded once."""
    return dctctrl.load(REFERENCE_TOML)


@pytest.fixture(scope="session")
def models(params):
    """``{variant: Model}`` for both variants, synchronizer 2 engaged."""
    return {v: dctctrl.build(params, v) for v in VARIANTS}


@pytest.fixture(scope="session")
def operating_points(models, params):
    """``{variant: OperatingPoint}`` (every lash in contact, ``op.p`` lash-free)."""
    return {v: linear.operating_point(m, params) for v, m in models.items()}
