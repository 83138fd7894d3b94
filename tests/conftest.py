"""Shared fixtures and builders for spinscope's tests."""

from __future__ import annotations

import numpy as np
import pytest

from spinscope.rig import Rig
from spinscope.sim.scene import reference_rig


@pytest.fixture(scope="session")
def rig() -> Rig:
    """The reference rig in its default place behind the near end."""
    return reference_rig()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
