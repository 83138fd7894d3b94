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


@pytest.fixture(scope="session")
def short_capture(tmp_path_factory):
    """A short simulated topspin serve (110 frames) and its truth, shared read-only."""
    from spinscope.sim.simulate import SimConfig, simulate_capture

    root = tmp_path_factory.mktemp("short-capture")
    res = simulate_capture(root / "serve", SimConfig(top=7, bottom=4, frames=110, seed=11,
                                                     t_launch=0.02), workers=2)
    return root / "serve", res.truth


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
