"""Derived coaching values of known spins."""

from __future__ import annotations

import numpy as np
import pytest

from spinscope.derived import breakdown


def test_breakdown_of_known_spins() -> None:
    d = [-1.0, 0.0, 0.0]  # served from the far end towards x = 0
    top = breakdown([0.0, -50.0, 0.0], d, speed_mps=8.0)
    assert top.spin_type == "topspin" and top.topspin_rps == pytest.approx(50)
    assert top.clock == "9:00" and top.rpm == pytest.approx(3000)
    assert top.spin_ratio == pytest.approx(2 * np.pi * 50 * 0.02 / 8.0)
    back = breakdown([0.0, 30.0, 0.0], d)
    assert back.spin_type == "backspin" and back.clock == "3:00"
    side = breakdown([0.0, 0.0, 40.0], d)
    assert side.spin_type == "sidespin" and side.sidespin_rps == pytest.approx(40)
    assert side.clock == "12:00"
    mixed = breakdown([0.0, -30.0, 30.0], d)
    assert mixed.spin_type == "mixed" and mixed.clock == "10:30"
    gyro = breakdown([-20.0, 0.0, 0.0], d)
    assert gyro.gyro_rps == pytest.approx(20) and gyro.spin_type == "mixed"
    assert breakdown([0.1, 0.0, 0.0], d).spin_type == "none"
