"""The 3D view (viser), one scene per browser, behind the service's login.

viser runs inside the API process on a loopback port that nothing outside
reaches: its websocket takes any origin and has no authentication (see
ECOSYSTEM.md). The dashboard asks the API for a *view* (``POST
/api/views``: a random token bound to the logged-in user), then embeds
``/viser/v/<token>/``; the service serves viser's client page there and
proxies its websocket, connecting upstream to ``ws://127.0.0.1:<port>/<token>``.
When viser sees that connection, the path tells which view it belongs to, and
the client gets its own scene (``client.scene``) holding the serves of that
view — so two coaches looking at different serves never overwrite each
other. ``PUT /api/views/<token>`` changes what a view shows (one serve, or
several overlaid for comparison).

The scene: the table (playing surface, white lines, net), both cameras as
frustums, per serve the smoothed trajectory coloured by phase (pre-bounce,
post-bounce), the raw triangulated points (outliers red), the marker cloud
around the ball, and each segment's signed spin axis as an arrow through the
ball at the segment's middle, labelled with its rate. Each client's camera
starts framed on the table and the flights (:func:`camera_pose`); viser's
control panel starts minimised.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spinscope.rig import TABLE_LENGTH_M, TABLE_WIDTH_M, rig_from_dict

log = logging.getLogger("spinscope.viewer")
PHASE_COLOURS = {"pre_bounce": (255, 140, 0), "post_bounce": (0, 160, 255)}
OVERLAY = [(255, 140, 0), (0, 160, 255), (40, 200, 90), (220, 50, 160), (240, 220, 40)]
NET_HEIGHT_M = 0.1525


#: the 3D view's vertical field of view (degrees), set with its initial camera
VIEW_FOV_DEG = 50.0

#: a view nobody has used for this long needs a new one (seconds)
VIEW_IDLE_S = 600.0


@dataclass
class View:
    """One 3D view: ``token`` names it in URLs; ``credential`` (an HttpOnly cookie
    on the view's path) and a live login (``login_hash``) of ``user_id`` are what
    open it; ``upstream`` is the path the proxy uses on viser's loopback port,
    never shown to a browser, so the bare token opens nothing there."""

    token: str
    user_id: int
    login_hash: str = ""
    credential: str = field(default_factory=lambda: secrets.token_urlsafe(24))
    upstream: str = field(default_factory=lambda: secrets.token_urlsafe(24))
    serves: list[dict[str, Any]] = field(default_factory=list)  # {id, result, rig}
    clients: list[Any] = field(default_factory=list)
    created: float = field(default_factory=time.time)
    last_used: float = field(default_factory=time.time)

    def idle(self, now: float | None = None) -> bool:
        return not self.clients and (now or time.time()) - self.last_used > VIEW_IDLE_S


class Viewer:
    """One viser server; views keyed by token; a scene per connected client."""

    def __init__(self, port: int = 0):
        import viser

        self.server = viser.ViserServer(host="127.0.0.1", port=port or 8099, verbose=False)
        self.port = int(self.server.get_port())  # viser moves to a free port if taken
        # A coach's view, not a developer's: no logo or share button, the
        # control panel (websocket URL, dev settings, scene tree) minimised.
        self.server.gui.configure_theme(show_logo=False, show_share_button=False,
                                        control_width="small")
        self.server.gui.main_panel.minimize()
        # The pose a new client starts from and "Reset View" returns to: the
        # table from behind the server's end, z up.
        pose = camera_pose(None)
        self.server.scene.set_up_direction("+z")
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        self.server.initial_camera.position = pose[0]
        self.server.initial_camera.look_at = pose[1]
        self.views: dict[str, View] = {}
        self.lock = threading.Lock()
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    def close(self) -> None:
        self.server.stop()

    # -- views ---------------------------------------------------------------

    def new_view(self, user_id: int, login_hash: str = "") -> View:
        token = secrets.token_urlsafe(18)
        with self.lock:
            # Views idle past their time are dropped.
            for k in [k for k, v in self.views.items() if v.idle()]:
                self.views.pop(k)
            v = View(token, user_id, login_hash)
            self.views[token] = v
        return v

    def by_upstream(self, path: str) -> View | None:
        return next((v for v in self.views.values()
                     if secrets.compare_digest(v.upstream, path)), None)

    def view(self, token: str) -> View | None:
        return self.views.get(token)

    def show(self, token: str, serves: list[dict[str, Any]]) -> None:
        v = self.views[token]
        v.serves = serves
        for client in list(v.clients):
            self._build(client, v)

    # -- viser callbacks -----------------------------------------------------

    def _token_of(self, client: Any) -> str | None:
        conn = self.server._websock_server._live_connections.get(client.client_id)
        path = getattr(getattr(conn, "request", None), "path", "") or ""
        return path.strip("/").split("?")[0] or None

    def _connect(self, client: Any) -> None:
        path = self._token_of(client)
        v = self.by_upstream(path or "")
        if v is None:  # not through the service's proxy: show nothing
            log.warning("viser client %s without a view; ignored", client.client_id)
            return
        v.clients.append(client)
        client.scene.set_up_direction("+z")
        self._build(client, v)

    def _disconnect(self, client: Any) -> None:
        for v in self.views.values():
            if client in v.clients:
                v.clients.remove(client)

    # -- the scene -----------------------------------------------------------

    def _build(self, client: Any, v: View) -> None:
        scene = client.scene
        with client.atomic():
            scene.remove_by_name("/spinscope")
            add_table(scene)
            for k, s in enumerate(v.serves):
                add_serve(scene, f"/spinscope/serve-{s['id']}", s["result"], s.get("rig"),
                          overlay=overlay_colour(k, len(v.serves)), cameras=k == 0)
            frame_camera(client, [s["result"] for s in v.serves])


def overlay_colour(k: int, n: int) -> tuple[int, int, int] | None:
    """The colour of the k-th of n serves shown together (None: one serve,
    coloured by phase). The dashboard's legend uses the same list."""
    return OVERLAY[k % len(OVERLAY)] if n > 1 else None


def camera_pose(results: list[dict[str, Any]] | None
                ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(position, look_at) that frames the table and every trajectory, seen
    from behind and above the server's end (where the first serve's flight
    comes from; x < 0 without one), a little to the right."""
    pts = [np.array([[0.0, 0.0, 0.0], [TABLE_LENGTH_M, TABLE_WIDTH_M, NET_HEIGHT_M]])]
    heading = 1.0  # +1: the flight runs towards +x
    for k, r in enumerate(results or []):
        traj = [p["xyz"] for p in r.get("trajectory", [])]
        if traj:
            pts.append(np.asarray(traj, float))
            if k == 0 and abs(traj[-1][0] - traj[0][0]) > 0.05:
                heading = 1.0 if traj[-1][0] > traj[0][0] else -1.0
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    centre = (lo + hi) / 2
    size = float(np.linalg.norm(hi - lo))
    # From the look-at point towards the camera: back along the flight, 35° to
    # the side, 30° up; the distance fits the extent in a 50° field of view
    # (VIEW_FOV_DEG, vertical) on a frame at least 4:3 wide.
    side, up = np.radians(35.0), np.radians(30.0)
    d = np.array([-heading * np.cos(side), -heading * np.sin(side), 0.0]) * np.cos(up) \
        + np.array([0.0, 0.0, np.sin(up)])
    pos = centre + d * max(size, 1.5)
    return (tuple(float(x) for x in pos),  # type: ignore[return-value]
            tuple(float(x) for x in centre))


def view_url(token: str, results: list[dict[str, Any]]) -> str:
    """The view's page with its initial camera in the query, which viser's
    client reads when it starts (and returns to on "Reset View")."""
    pos, look = camera_pose(results)

    def vec(v: tuple[float, float, float]) -> str:
        return ",".join(f"{x:.3f}" for x in v)

    return (f"/viser/v/{token}/?initialCameraPosition={vec(pos)}"
            f"&initialCameraLookAt={vec(look)}&initialCameraUp=0,0,1"
            f"&initialCameraFov={np.radians(VIEW_FOV_DEG):.4f}")


def frame_camera(client: Any, results: list[dict[str, Any]]) -> None:
    """Put a connected client's camera on the table and the flights (when what
    its view shows changes). viser moves ``look_at`` along with ``position``,
    so the position is set first. A client that is just starting applies its
    initial camera after this: the page's URL carries that (:func:`view_url`)."""
    pos, look = camera_pose(results)
    client.camera.up_direction = (0.0, 0.0, 1.0)
    client.camera.position = pos
    client.camera.look_at = look


def add_table(scene: Any) -> None:
    """The playing surface, its white lines and the net. Each is its own node
    under /spinscope: a child of the surface's box would inherit its offset
    (half a table) and float beside it."""
    L, W = TABLE_LENGTH_M, TABLE_WIDTH_M
    scene.add_box("/spinscope/table", color=(20, 50, 110), dimensions=(L, W, 0.02),
                  position=(L / 2, W / 2, -0.01))
    z = 0.001
    lines = [
        [(0, 0, z), (L, 0, z)], [(L, 0, z), (L, W, z)], [(L, W, z), (0, W, z)],
        [(0, W, z), (0, 0, z)], [(0, W / 2, z), (L, W / 2, z)],
    ]
    scene.add_line_segments("/spinscope/table-lines", points=np.array(lines, np.float32),
                            colors=(240, 240, 240), thickness=0.015)
    scene.add_box("/spinscope/net", color=(230, 230, 230), opacity=0.45,
                  dimensions=(0.004, W + 0.3, NET_HEIGHT_M),
                  position=(L / 2, W / 2, NET_HEIGHT_M / 2))


def add_serve(scene: Any, name: str, result: dict[str, Any], rig: dict[str, Any] | None,
              overlay: tuple[int, int, int] | None = None, cameras: bool = True) -> None:
    traj = result.get("trajectory", [])
    bounce = result.get("bounce")
    b_frame = bounce["frame"] if bounce else None
    for phase, sel in (("pre_bounce", lambda f: b_frame is None or f <= b_frame),
                       ("post_bounce", lambda f: b_frame is not None and f >= b_frame)):
        pts = np.array([p["xyz"] for p in traj if sel(p["frame"])], np.float32)
        if len(pts) >= 2:
            scene.add_spline_catmull_rom(f"{name}/trajectory/{phase}", points=pts,
                                         color=overlay or PHASE_COLOURS[phase], thickness=0.006)
    raw = result.get("raw_points", [])
    if raw:
        pts = np.array([p["xyz"] for p in raw], np.float32)
        cols = np.array([(170, 170, 170) if p.get("inlier", True) else (230, 40, 40)
                         for p in raw], np.uint8)
        scene.add_point_cloud(f"{name}/raw", points=pts, colors=cols, point_size=0.006)
    markers = result.get("markers", [])
    if markers:
        pts = np.array([m["xyz"] for m in markers], np.float32)
        cols = np.array([(30, 90, 255) if m.get("kind") == "dot" else (255, 200, 0)
                         for m in markers], np.uint8)
        scene.add_point_cloud(f"{name}/markers", points=pts, colors=cols, point_size=0.004)
    if bounce:
        scene.add_icosphere(f"{name}/bounce", radius=0.012, color=(255, 255, 255),
                            position=tuple(bounce["xyz"]))
    by_frame = {p["frame"]: np.asarray(p["xyz"]) for p in traj}
    for seg in result.get("segments", []):
        if seg.get("axis") is None or not seg.get("frames"):
            continue
        mid = (seg["frames"][0] + seg["frames"][1]) // 2
        near = min(by_frame, key=lambda f: abs(f - mid)) if by_frame else None
        if near is None:
            continue
        c = by_frame[near]
        rps = float(seg["spin_rps"])
        # Long enough to see from across the table: 0.25 m, plus 1 mm per rps.
        length = 0.25 + 0.001 * abs(rps)
        a = np.asarray(seg["axis"]) * length / 2
        colour = overlay or PHASE_COLOURS.get(seg["phase"], (255, 255, 255))
        scene.add_arrows(f"{name}/axis/{seg['phase']}",
                         points=np.array([[c - a, c + a]], np.float32), colors=colour,
                         shaft_radius=0.012, head_radius=0.03, head_length=0.06)
        scene.add_label(f"{name}/axis-label/{seg['phase']}", f"{rps:.1f} rps",
                        position=tuple(c + a * 1.1), font_screen_scale=1.2)
        scene.add_icosphere(f"{name}/ball/{seg['phase']}", radius=0.02, opacity=0.5,
                            color=(255, 150, 40), position=tuple(c))
    if cameras and rig is not None:
        add_cameras(scene, rig)


def add_cameras(scene: Any, rig_obj: dict[str, Any]) -> None:
    from scipy.spatial.transform import Rotation

    try:
        rig = rig_from_dict(rig_obj)
    except Exception:  # a rig that does not parse is simply not drawn
        return
    W, H = rig.image_size
    for view in ("left", "right"):
        cam = rig.camera(view)
        world_from_cam = rig.cam_from_world(view).inverse()
        R_wc, c = world_from_cam.R, world_from_cam.t
        fov = 2 * np.arctan(H / (2 * cam.K[1, 1]))
        q = Rotation.from_matrix(R_wc).as_quat()  # x, y, z, w
        scene.add_camera_frustum(f"/spinscope/cameras/{view}", fov=float(fov), aspect=W / H,
                                 scale=0.15, color=(200, 200, 200),
                                 wxyz=(q[3], q[0], q[1], q[2]), position=tuple(c))
