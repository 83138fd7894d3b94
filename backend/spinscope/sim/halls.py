"""Random halls for the table-corner finder: where the rig stands, the table's
colour, the light, the net posts, the sensor.

``random_hall(seed)`` gives a rig (with the exact projections of the table
corners in ``table_corners_px``) and an :class:`Appearance`; ``hall_frames``
renders the two empty frames a person would pick corners on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from spinscope.calibrate.check import check_rig
from spinscope.rig import REFERENCE_LEFT, REFERENCE_RIGHT, Camera, Rig

from .render import Appearance, Sensor, render_background
from .scene import RigPlacement, place_rig

#: playing-surface colours (linear BGR): ITTF blue, green, black, a grey-blue, a faded blue
TABLE_COLOURS: dict[str, tuple[float, float, float]] = {
    "blue": (0.32, 0.14, 0.06),
    "green": (0.10, 0.30, 0.07),
    "black": (0.035, 0.035, 0.04),
    "grey-blue": (0.30, 0.25, 0.20),
    "faded blue": (0.45, 0.30, 0.18),
}


@dataclass(frozen=True)
class Hall:
    rig: Rig
    appearance: Appearance
    table: str
    seed: int

    def describe(self) -> str:
        a = self.appearance
        return (f"hall {self.seed}: {self.table} table, brightness {a.brightness:.2f}, light "
                f"falloff {a.light_falloff:.2f}, spot {a.light_spot:.2f}, noise "
                f"{a.noise_sigma:.1f} DN{', Bayer' if a.bayer else ''}"
                f"{f', JPEG {a.jpeg_quality}' if a.jpeg_quality else ''}")


def _lens(cam: Camera, scale: float) -> Camera:
    K = cam.K.copy()
    K[0, 0] *= scale
    K[1, 1] *= scale
    return Camera(K, cam.dist)


def random_hall(seed: int, margin_px: float = 15.0, clear_of_net: bool = True) -> Hall:
    """A hall whose table both cameras see whole (as anyone sets a rig up), its
    corners at least ``margin_px`` inside both images and, with ``clear_of_net``,
    its far corners not hidden behind the net's tape (the rig check's ``net`` item;
    a rig that low is told to go higher)."""
    rng = np.random.default_rng(10_000 + seed)
    while True:
        placement = RigPlacement(behind_m=float(rng.uniform(1.3, 3.2)),
                                 height_m=float(rng.uniform(0.5, 1.2)),
                                 aim_x_m=float(rng.uniform(0.9, 1.5)),
                                 lateral_m=float(rng.uniform(-0.25, 0.25)))
        zoom = float(rng.uniform(0.9, 1.1)) if placement.behind_m > 2.0 else \
            float(rng.uniform(0.8, 0.95))
        rig = place_rig(placement, left=_lens(REFERENCE_LEFT, zoom),
                        right=_lens(REFERENCE_RIGHT, zoom))
        assert rig.table_corners_px is not None
        W, H = rig.image_size
        px = np.vstack(list(rig.table_corners_px.values()))
        if np.all(np.isfinite(px)) and px[:, 0].min() >= margin_px and \
                px[:, 1].min() >= margin_px and px[:, 0].max() <= W - 1 - margin_px and \
                px[:, 1].max() <= H - 1 - margin_px:
            if not clear_of_net or check_rig(rig).item("net").ok:
                break
    table = list(TABLE_COLOURS)[seed % len(TABLE_COLOURS)]
    app = Appearance(
        table_bgr=TABLE_COLOURS[table],
        brightness=float(rng.uniform(0.55, 1.4)),
        light_falloff=float(rng.uniform(0.0, 0.5)),
        light_spot=float(rng.uniform(0.0, 0.8)),
        light_spot_xy=(float(rng.uniform(0.3, 2.4)), float(rng.uniform(0.2, 1.3))),
        noise_sigma=float(rng.uniform(1.0, 4.0)),
        bayer=bool(rng.random() < 0.3),
        jpeg_quality=int(rng.integers(80, 95)) if rng.random() < 0.3 else None,
        net_posts=True,
        flicker=0.0,
    )
    return Hall(rig, app, table, seed)


def hall_frames(hall: Hall) -> dict[str, NDArray[np.uint8]]:
    """The empty hall as each camera records it (BGR)."""
    rng = np.random.default_rng(hall.seed)
    out = {}
    for view in ("left", "right"):
        bg = render_background(hall.rig, view, hall.appearance)
        out[view] = Sensor(hall.appearance, rng).record(bg.radiance, np.ones(3))
    return out
