"""2D detections and the detector interface.

A detector turns a pair of synchronised frames into, per view, the ball's
centre and radius in raw pixels and any dot / X marker centres, each with a
score. Detectors are looked up by name in :data:`REGISTRY` so the pipeline,
the CLI (``--detector``) and the service pick one without knowing its module.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
from numpy.typing import NDArray

Image = NDArray[np.uint8]
MarkerKind = Literal["dot", "x"]


@dataclass(frozen=True)
class BallDetection:
    """Ball centre ``(u, v)`` and radius in raw pixels, score in 0–1."""

    u: float
    v: float
    radius_px: float
    score: float = 1.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.u) and np.isfinite(self.v) and self.radius_px > 0):
            raise ValueError(f"BallDetection: bad centre/radius ({self.u}, {self.v}, "
                             f"{self.radius_px})")


@dataclass(frozen=True)
class MarkerDetection:
    """A marker centre ``(u, v)`` in raw pixels, its kind and score.

    ``radial`` is the distance from the ball centre in ball radii (0 = centre
    of the disc, 1 = silhouette); markers near the silhouette are foreshortened.
    ``other_score`` is the detector's score for the *other* kind at the same
    place (0–1), where it knows one: the dot/X identity evidence is ``score``
    against it (:func:`kind_logit`). None where the detector gives none.
    """

    u: float
    v: float
    kind: MarkerKind
    score: float = 1.0
    radial: float = 0.0
    other_score: float | None = None


# Score assumed for the other kind where a detector reports a marker of one
# kind alone: about its reporting threshold (the other kind did not fire).
ABSENT_OTHER_SCORE = 0.1
# Log-odds are capped: no single blob is surer than ~95 % of its kind.
MAX_KIND_LOGIT = 3.0


def kind_logit(score: float, other_score: float | None) -> float:
    """Evidence (log-odds) that a marker is the kind it was reported as, from
    its score and the other kind's score at the same place: 0 where the two
    are equal (a blurred blob), positive where its own kind is the clearer,
    negative where the other kind is. Capped at ±:data:`MAX_KIND_LOGIT`."""
    other = ABSENT_OTHER_SCORE if other_score is None else other_score
    eps = 0.05
    return float(np.clip(np.log((score + eps) / (other + eps)), -MAX_KIND_LOGIT,
                         MAX_KIND_LOGIT))


@dataclass(frozen=True)
class ViewDetection:
    """Everything one detector found in one view of one frame."""

    ball: BallDetection | None = None
    markers: tuple[MarkerDetection, ...] = ()
    alternatives: tuple[ViewDetection, ...] = ()  # other ball candidates, best first

    def best(self, kind: MarkerKind) -> MarkerDetection | None:
        found = [m for m in self.markers if m.kind == kind]
        return max(found, key=lambda m: m.score) if found else None


@dataclass(frozen=True)
class FrameDetections:
    """Per-frame detections of both views (index = frame number)."""

    left: list[ViewDetection]
    right: list[ViewDetection]
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if len(self.left) != len(self.right):
            raise ValueError("FrameDetections: left and right differ in length")

    def __len__(self) -> int:
        return len(self.left)

    def ball_px(self, view: str) -> NDArray[np.float64]:
        """(T,3) array of u, v, radius (NaN where no ball)."""
        dets = self.left if view == "left" else self.right
        out = np.full((len(dets), 3), np.nan)
        for i, d in enumerate(dets):
            if d.ball is not None:
                out[i] = (d.ball.u, d.ball.v, d.ball.radius_px)
        return out


# -- when the ball has left -------------------------------------------------

Vec2 = tuple[float, float]


@dataclass
class _ViewExit:
    last: tuple[int, float, float] | None = None  # frame, u, v of the newest ball
    step: Vec2 | None = None  # its move from the frame before, where both were seen
    left_at: int | None = None  # the frame from which it is out of the view


class ExitWatch:
    """Tells when the ball has left both views for good, so that the frames
    after it need not be searched (a recording often runs on well after the
    ball is gone: the service's demo serve has the ball in 106 of its 300).

    A view's ball has *left* when its last move, carried on for up to ``lead``
    frames, takes its centre out of the image — a ball whose centre is out is
    never reported — through any border but the one world-up points to in that
    view (``up_px``: a ball rising out of the top falls back in), and nothing
    has been found in that view since. The search ends once the ball has been
    seen in both views in ``min_seen`` frames and has been gone from both for
    ``quiet`` frames. Anything found in a view after its ball left (a second
    ball, a person) undoes that view's exit: with doubt, every frame is
    searched, as without the watch. Pure: detections in, a yes/no out.
    """

    def __init__(self, image_size: tuple[int, int], up_px: tuple[Vec2, Vec2] = ((0.0, -1.0),
                 (0.0, -1.0)), min_seen: int = 8, quiet: int = 8, lead: int = 4):
        self.size = image_size
        self.up = up_px
        self.min_seen, self.quiet, self.lead = min_seen, quiet, lead
        self.views = (_ViewExit(), _ViewExit())
        self.seen_both = 0

    def update(self, index: int, left: ViewDetection, right: ViewDetection) -> bool:
        """Take frame ``index``'s detections; True when no later frame needs searching."""
        both = left.ball is not None and right.ball is not None
        self.seen_both += both
        for k, d in enumerate((left, right)):
            self._update_view(self.views[k], self.up[k], index, d)
        if self.seen_both < self.min_seen:
            return False
        return all(v.left_at is not None and index - v.left_at + 1 >= self.quiet
                   for v in self.views)

    def _update_view(self, s: _ViewExit, up: Vec2, index: int, d: ViewDetection) -> None:
        if d.ball is not None:
            last = s.last
            s.step = (d.ball.u - last[1], d.ball.v - last[2]) \
                if last is not None and last[0] == index - 1 else None
            s.last = (index, d.ball.u, d.ball.v)
            s.left_at = None
            return
        if s.left_at is None and s.last is not None and s.last[0] == index - 1 \
                and s.step is not None and self._carried_out(s.last[1], s.last[2], s.step, up):
            s.left_at = index

    def _carried_out(self, u: float, v: float, step: Vec2, up: Vec2) -> bool:
        w, h = self.size
        for k in range(1, self.lead + 1):
            pu, pv = u + k * step[0], v + k * step[1]
            out = [n for n, crossed in (((-1.0, 0.0), pu < -0.5), ((1.0, 0.0), pu > w - 0.5),
                                        ((0.0, -1.0), pv < -0.5), ((0.0, 1.0), pv > h - 0.5))
                   if crossed]
            if out:
                # Out through a corner counts if either border may.
                return any(nu * up[0] + nv * up[1] <= 0.5 for nu, nv in out)
        return False


class Detector(Protocol):
    """Finds the ball and its markers in synchronised frame pairs.

    ``prepare`` gets a few frames of the whole recording (spread over it) before
    detection starts, for detectors that model the static background; then
    ``detect`` is called once per frame pair, in frame order.
    """

    name: str

    def prepare(self, sample_left: Sequence[Image], sample_right: Sequence[Image]) -> None: ...

    def detect(self, index: int, left: Image, right: Image
               ) -> tuple[ViewDetection, ViewDetection]: ...


REGISTRY: dict[str, Callable[..., Detector]] = {}


def register(name: str) -> Callable[[Callable[..., Detector]], Callable[..., Detector]]:
    def deco(factory: Callable[..., Detector]) -> Callable[..., Detector]:
        REGISTRY[name] = factory
        return factory
    return deco


def _register_builtin() -> None:
    from spinscope.detect import learned, yolo_twostage  # noqa: F401  (register themselves)

    from . import classical  # noqa: F401


def available_detectors() -> list[str]:
    _register_builtin()
    return sorted(REGISTRY)


def make_detector(name: str, **options: Any) -> Detector:
    """Build a registered detector; unknown names list the known ones."""
    _register_builtin()

    if name not in REGISTRY:
        raise ValueError(f"unknown detector {name!r}; available: {', '.join(sorted(REGISTRY))}")
    return REGISTRY[name](**options)
