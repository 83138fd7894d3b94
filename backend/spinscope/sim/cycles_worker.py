"""The Cycles render worker: runs inside Blender's Python (``bpy``), never in spinscope's.

``bpy`` pins its own numpy (1.26) and holds one global scene per process, so
it lives in its own interpreter (``make cycles``: ``.venv-cycles``) and
:mod:`spinscope.sim.cycles` drives it over a pipe. This file imports only
``bpy``, ``bmesh``, ``mathutils``, numpy and the standard library.

Protocol: one JSON request per line on stdin; after each, one JSON reply line
on the file descriptor given as ``argv[1]`` (Blender's own log goes to
stdout). Requests:

* ``{"op": "scene", "geometry": {...}, "look": {...}}`` builds the hall and
  the ball (replacing any earlier scene);
* ``{"op": "render", "camera": {...}, "box": [x0, y0, x1, y1],
  "ball": [[x, y, z, qw, qx, qy, qz], ...] | null, "samples": n,
  "denoise": "fast" | "high", "matte": false, "out": "path.npy"}`` renders
  the pinhole image's pixels ``box`` (top-down, OpenCV pixel indices) with
  the ball's poses spread evenly over the shutter (none: no ball), and
  writes linear RGB float32 (h, w, 3), top row first;
  ``matte`` paints the ball a bright emitter (its silhouette, for tests).

World frame = the table frame of FORMATS.md (metres); the ball's body frame
has the dot on +z and the X on −z with its arms along x = ±y.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
from typing import Any

# This folder holds spinscope's cycles.py, which would shadow Blender's own
# ``cycles`` add-on: take it off the path before bpy loads its add-ons.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import bpy  # noqa: E402  # isort: skip
import bmesh  # noqa: E402  # isort: skip
import numpy as np  # noqa: E402
from mathutils import Matrix, Quaternion  # noqa: E402

TEX_W, TEX_H = 2048, 1024


# ---------------------------------------------------------------------------
# Materials


def _principled(name: str, rgb: Any, rough: float, **kw: float) -> Any:
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    b = m.node_tree.nodes["Principled BSDF"]
    b.inputs["Base Color"].default_value = (*[float(c) for c in rgb], 1.0)
    b.inputs["Roughness"].default_value = float(rough)
    for key, value in kw.items():
        b.inputs[key].default_value = value
    return m


def _emission(name: str, rgb: Any, strength: float) -> Any:
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    nt = m.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    e = nt.nodes.new("ShaderNodeEmission")
    e.inputs["Color"].default_value = (*[float(c) for c in rgb], 1.0)
    e.inputs["Strength"].default_value = float(strength)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(e.outputs[0], out.inputs["Surface"])
    return m


def _image(name: str, rgba: np.ndarray) -> Any:
    """A float image from (h, w, 4) linear RGBA, top row first."""
    h, w = rgba.shape[:2]
    img = bpy.data.images.new(name, w, h, alpha=True, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    img.pixels.foreach_set(np.ascontiguousarray(rgba[::-1], np.float32).ravel())
    img.pack()
    return img


def _textured(name: str, rgba: np.ndarray, rough: float, flat_axes: str = "XY") -> Any:
    """A material whose colour is an image over the object's generated coordinates."""
    m = _principled(name, (1, 1, 1), rough)
    nt = m.node_tree
    tc = nt.nodes.new("ShaderNodeTexCoord")
    sep = nt.nodes.new("ShaderNodeSeparateXYZ")
    comb = nt.nodes.new("ShaderNodeCombineXYZ")
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = _image(name, rgba)
    tex.extension = "EXTEND"
    nt.links.new(tc.outputs["Generated"], sep.inputs[0])
    nt.links.new(sep.outputs[flat_axes[0]], comb.inputs["X"])
    nt.links.new(sep.outputs[flat_axes[1]], comb.inputs["Y"])
    nt.links.new(comb.outputs[0], tex.inputs["Vector"])
    nt.links.new(tex.outputs["Color"], nt.nodes["Principled BSDF"].inputs["Base Color"])
    return m


# ---------------------------------------------------------------------------
# The ball's surface: dot, X, seam, logo and wear painted into one texture


def _sd_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    pa, ba = p - a, b - a
    h = np.clip((pa @ ba) / (ba @ ba), 0.0, 1.0)
    return np.asarray(np.linalg.norm(pa - h[..., None] * ba, axis=-1))


def ball_texture(look: dict[str, Any], radius: float) -> np.ndarray:
    """(TEX_H, TEX_W, 4) RGBA: colour and, in alpha, how much ink covers the point.

    Texture space t = (body z, body x, body y) under Blender's spherical map
    (u = (1 − atan2(tx, ty)/π)/2, v = 1 − acos(tz)/π): both markers sit on its
    equator, far from the map's poles.
    """
    rng = np.random.default_rng(int(look["seed"]))
    u = (np.arange(TEX_W) + 0.5) / TEX_W
    v = 1.0 - (np.arange(TEX_H) + 0.5) / TEX_H  # top row first
    phi = math.pi * (1 - 2 * u)[None, :]
    theta = math.pi * (1 - v)[:, None]
    tz = np.cos(theta) * np.ones_like(phi)
    tx = np.sin(theta) * np.sin(phi)
    ty = np.sin(theta) * np.cos(phi)
    n = np.stack([ty, tz, tx], axis=-1)  # body (x, y, z)
    m = look["markers"]
    bleed = max(float(m["bleed_m"]), 1e-5)

    def coverage(sd: np.ndarray) -> np.ndarray:  # signed distance (m) -> ink 0..1
        return np.asarray(np.clip(0.5 - sd / bleed, 0.0, 1.0))

    # The dot: a disc around +z (arc distance on the sphere).
    ang = np.arccos(np.clip(n[..., 2], -1, 1))
    ink = coverage(radius * ang - m["dot_diameter_m"] / 2)
    # The X around −z: two strokes along x = ±y in the tangent plane.
    a, b = radius * n[..., 0], radius * n[..., 1]
    half = m["x_size_m"] / 2 / math.sqrt(2)
    p = np.stack([a, b], axis=-1)
    s1 = _sd_segment(p, np.array([-half, -half]), np.array([half, half]))
    s2 = _sd_segment(p, np.array([-half, half]), np.array([half, -half]))
    sd_x = np.minimum(s1, s2) - m["x_line_m"] / 2
    sd_x = np.where(n[..., 2] < 0, sd_x, 1.0)
    ink = np.maximum(ink, coverage(sd_x))
    ball = look["ball"]
    base = np.ones((*n.shape[:2], 3)) * np.asarray(ball["rgb"])
    # Wear: a faint low-frequency dirt field.
    if ball["wear"] > 0:
        coarse = rng.random((16, 32))
        field = np.kron(coarse, np.ones((TEX_H // 16, TEX_W // 32)))
        for axis in (0, 1):  # cheap smoothing: a box filter along both axes
            field = (np.roll(field, 24, axis) + field + np.roll(field, -24, axis)) / 3
        base *= (1.0 - ball["wear"] * field)[..., None]
    # The seam: a great circle, slightly darker or lighter.
    if ball["seam"]:
        ns = np.asarray(ball["seam_normal"])
        on = np.abs(n @ ns) * radius < 0.0004
        base[on] *= ball["seam_gain"]
    colour = base * (1 - ink[..., None]) + ink[..., None] * np.asarray(m["ink_rgb"])
    # The printed logo: a few short bars, lighter than a marker.
    if ball["logo"]:
        c = np.asarray(ball["logo_dir"])
        e1 = np.cross(c, [0.0, 0.0, 1.0] if abs(c[2]) < 0.9 else [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(c, e1)
        front = n @ c > 0.8
        la, lb = radius * (n @ e1), radius * (n @ e2)
        logo = np.zeros(n.shape[:2])
        for k in range(int(ball["logo_letters"])):
            x0 = -0.004 + 0.0022 * k
            bar = (np.abs(la - x0) < 0.0004) & (np.abs(lb) < 0.0014)
            logo = np.maximum(logo, bar & front)
        ring = front & (np.abs(np.hypot(la, lb + 0.0032) - 0.0011) < 0.0003)
        logo = np.maximum(logo, ring)
        k = float(ball["logo_strength"]) * logo
        colour = colour * (1 - k[..., None]) + k[..., None] * np.asarray(ball["logo_rgb"])
    return np.concatenate([colour, ink[..., None]], axis=-1).astype(np.float32)


def _ball_material(look: dict[str, Any], radius: float) -> Any:
    ball = look["ball"]
    m = _principled("ball", (1, 1, 1), ball["roughness"])
    nt = m.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    bsdf.inputs["Coat Weight"].default_value = float(ball["coat"])
    bsdf.inputs["Coat Roughness"].default_value = 0.15
    bsdf.inputs["Specular IOR Level"].default_value = float(ball["specular"])
    # No sub-surface light (celluloid's faint translucency): its random walk
    # tripled a crop's render time. The look's "subsurface" is not drawn.
    tc = nt.nodes.new("ShaderNodeTexCoord")
    sep = nt.nodes.new("ShaderNodeSeparateXYZ")
    comb = nt.nodes.new("ShaderNodeCombineXYZ")
    nt.links.new(tc.outputs["Object"], sep.inputs[0])
    nt.links.new(sep.outputs["Z"], comb.inputs["X"])
    nt.links.new(sep.outputs["X"], comb.inputs["Y"])
    nt.links.new(sep.outputs["Y"], comb.inputs["Z"])
    # The sphere projection reads its vector as generated coordinates (0..1,
    # centred on 0.5): object coordinates scaled by 1 / 2r and moved by 0.5.
    scale = nt.nodes.new("ShaderNodeVectorMath")
    scale.operation = "MULTIPLY_ADD"
    scale.inputs[1].default_value = (0.5 / radius,) * 3
    scale.inputs[2].default_value = (0.5, 0.5, 0.5)
    nt.links.new(comb.outputs[0], scale.inputs[0])
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = _image("ball", ball_texture(look, radius))
    tex.projection = "SPHERE"
    tex.interpolation = "Linear"
    nt.links.new(scale.outputs[0], tex.inputs["Vector"])
    nt.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    mix = nt.nodes.new("ShaderNodeMix")
    mix.data_type = "FLOAT"
    mix.inputs["A"].default_value = float(ball["roughness"])
    mix.inputs["B"].default_value = float(look["markers"]["ink_roughness"])
    nt.links.new(tex.outputs["Alpha"], mix.inputs["Factor"])
    nt.links.new(mix.outputs["Result"], bsdf.inputs["Roughness"])
    # A slight surface texture (the matt finish of a real ball).
    noise = nt.nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value = 4000.0
    bump = nt.nodes.new("ShaderNodeBump")
    bump.inputs["Strength"].default_value = float(ball["bump"])
    bump.inputs["Distance"].default_value = 0.00005
    nt.links.new(tc.outputs["Object"], noise.inputs["Vector"])
    nt.links.new(noise.outputs["Fac"], bump.inputs["Height"])
    nt.links.new(bump.outputs["Normal"], bsdf.inputs["Normal"])
    return m


def _net_material(rgb: Any) -> Any:
    """Dark threads on a 15 mm mesh, see-through between them."""
    m = bpy.data.materials.new("net")
    m.use_nodes = True
    nt = m.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    tc = nt.nodes.new("ShaderNodeTexCoord")
    sep = nt.nodes.new("ShaderNodeSeparateXYZ")
    nt.links.new(tc.outputs["Object"], sep.inputs[0])
    threads = []
    for axis in ("Y", "Z"):
        mul = nt.nodes.new("ShaderNodeMath")
        mul.operation = "MULTIPLY"
        mul.inputs[1].default_value = 1 / 0.015
        nt.links.new(sep.outputs[axis], mul.inputs[0])
        fr = nt.nodes.new("ShaderNodeMath")
        fr.operation = "FRACT"
        nt.links.new(mul.outputs[0], fr.inputs[0])
        lt = nt.nodes.new("ShaderNodeMath")
        lt.operation = "LESS_THAN"
        lt.inputs[1].default_value = 0.12
        nt.links.new(fr.outputs[0], lt.inputs[0])
        threads.append(lt)
    mx = nt.nodes.new("ShaderNodeMath")
    mx.operation = "MAXIMUM"
    nt.links.new(threads[0].outputs[0], mx.inputs[0])
    nt.links.new(threads[1].outputs[0], mx.inputs[1])
    diffuse = nt.nodes.new("ShaderNodeBsdfDiffuse")
    diffuse.inputs["Color"].default_value = (*rgb, 1.0)
    clear = nt.nodes.new("ShaderNodeBsdfTransparent")
    mix = nt.nodes.new("ShaderNodeMixShader")
    nt.links.new(mx.outputs[0], mix.inputs["Fac"])
    nt.links.new(clear.outputs[0], mix.inputs[1])
    nt.links.new(diffuse.outputs[0], mix.inputs[2])
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(mix.outputs[0], out.inputs["Surface"])
    return m


# ---------------------------------------------------------------------------
# Geometry


def _box(name: str, lo: Any, hi: Any, mat: Any) -> Any:
    me = bpy.data.meshes.new(name)
    bm = bmesh.new()
    bmesh.ops.create_cube(bm, size=1.0)
    bm.to_mesh(me)
    bm.free()
    ob = bpy.data.objects.new(name, me)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    ob.location = tuple((lo + hi) / 2)
    ob.scale = tuple(np.maximum(hi - lo, 1e-5))
    me.materials.append(mat)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _plane(name: str, centre: Any, size: tuple[float, float], rot_euler: Any, mat: Any) -> Any:
    me = bpy.data.meshes.new(name)
    bm = bmesh.new()
    bmesh.ops.create_grid(bm, x_segments=1, y_segments=1, size=0.5)
    bm.to_mesh(me)
    bm.free()
    ob = bpy.data.objects.new(name, me)
    ob.location = tuple(centre)
    ob.scale = (size[0], size[1], 1.0)
    ob.rotation_euler = tuple(rot_euler)
    me.materials.append(mat)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _sphere(name: str, centre: Any, radius: float, mat: Any, segments: int = 24) -> Any:
    me = bpy.data.meshes.new(name)
    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=segments, v_segments=segments // 2, radius=radius)
    bm.to_mesh(me)
    bm.free()
    for p in me.polygons:
        p.use_smooth = True
    ob = bpy.data.objects.new(name, me)
    ob.location = tuple(centre)
    me.materials.append(mat)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _board_texture(rng: np.random.Generator, w: int = 512, h: int = 128) -> np.ndarray:
    """Advertising: coloured fields, stripes, and round logos (orange and white among them)."""
    img = np.ones((h, w, 4), np.float32)
    img[..., :3] = rng.uniform(0.02, 0.6, 3)
    x = np.arange(w)[None, :]
    y = np.arange(h)[:, None]
    for _ in range(int(rng.integers(2, 6))):
        x0, x1 = sorted(rng.integers(0, w, 2))
        img[:, x0:x1, :3] = rng.uniform(0.02, 0.8, 3)
    for _ in range(int(rng.integers(1, 4))):
        cx, cy, r = rng.uniform(0, w), rng.uniform(0.2 * h, 0.8 * h), rng.uniform(8, 40)
        disc = (x - cx) ** 2 + (y - cy) ** 2 < r * r
        rgb = [(0.97, 0.38, 0.06), (0.9, 0.9, 0.87), (0.9, 0.7, 0.05)][int(rng.integers(0, 3))]
        img[disc, :3] = rgb
    return img


def _person(name: str, x: float, y: float, floor: float, height: float, shirt: Any,
            skin: Any, trousers: Any) -> None:
    s = height / 1.75
    leg = _principled(f"{name}-trousers", trousers, 0.8)
    top = _principled(f"{name}-shirt", shirt, 0.7)
    face = _principled(f"{name}-skin", skin, 0.5, **{"Subsurface Weight": 0.3})
    for dy in (-0.09, 0.09):
        _box(f"{name}-leg{dy}", (x - 0.07, y + dy - 0.06, floor), (x + 0.07, y + dy + 0.06,
             floor + 0.85 * s), leg)
    _box(f"{name}-body", (x - 0.12, y - 0.21, floor + 0.85 * s), (x + 0.12, y + 0.21,
         floor + 1.45 * s), top)
    for dy in (-0.27, 0.27):
        _box(f"{name}-arm{dy}", (x - 0.05, y + dy - 0.05, floor + 0.8 * s),
             (x + 0.05, y + dy + 0.05, floor + 1.42 * s), top)
    _sphere(f"{name}-head", (x, y, floor + 1.6 * s), 0.11 * s, face)


def build_scene(geometry: dict[str, Any], look: dict[str, Any]) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.use_denoising = True
    sc.cycles.denoiser = "OPENIMAGEDENOISE"
    sc.cycles.max_bounces = 3
    sc.cycles.diffuse_bounces = 2
    sc.cycles.glossy_bounces = 2
    sc.cycles.transmission_bounces = 2
    sc.cycles.transparent_max_bounces = 8
    sc.cycles.caustics_reflective = False
    sc.cycles.caustics_refractive = False
    sc.cycles.seed = int(look["seed"]) % 100000
    sc.render.threads_mode = "FIXED"
    sc.render.threads = int(os.environ.get("SPINSCOPE_CYCLES_THREADS", os.cpu_count() or 2))
    sc.view_settings.view_transform = "Standard"
    sc.render.image_settings.file_format = "OPEN_EXR"
    sc.render.image_settings.color_depth = "32"
    sc.render.image_settings.exr_codec = "NONE"
    sc.render.use_motion_blur = True
    sc.render.motion_blur_shutter = 1.0
    sc.render.motion_blur_position = "CENTER"
    sc.render.use_border = True
    sc.render.use_crop_to_border = True
    sc.render.use_persistent_data = os.environ.get("SPINSCOPE_CYCLES_PERSISTENT", "1") == "1"
    sc.render.resolution_percentage = 100
    world = bpy.data.worlds.new("hall")
    world.use_nodes = True
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (*look["ambient_rgb"], 1.0)
    bg.inputs["Strength"].default_value = float(look["ambient"])
    sc.world = world

    g = geometry
    L, W, fz = g["table_length"], g["table_width"], g["floor_z"]
    rng = np.random.default_rng(int(look["seed"]) + 7)
    floor = _principled("floor", look["floor_rgb"], look["floor_roughness"])
    _plane("floor", (L / 2, W / 2, fz), (40.0, 40.0), (0, 0, 0), floor)
    wall = _principled("wall", look["wall_rgb"], 0.9)
    fx = g["far_wall_x"]
    y0, y1 = g["side_wall_y"]
    _plane("far-wall", (fx, W / 2, fz + 4), (40.0, 8.0), (math.pi / 2, 0, math.pi / 2), wall)
    _plane("near-wall", (-6.0, W / 2, fz + 4), (40.0, 8.0), (math.pi / 2, 0, math.pi / 2), wall)
    for yy in (y0, y1):
        _plane(f"side-wall{yy}", (L / 2, yy, fz + 4), (40.0, 8.0), (math.pi / 2, 0, 0), wall)
    _plane("ceiling", (L / 2, W / 2, fz + 6.0), (40.0, 40.0), (math.pi, 0, 0),
           _principled("ceiling", (0.5, 0.5, 0.5), 0.9))
    # Table: top, lines, the frame underneath, legs.
    table = _principled("table", look["table_rgb"], look["table_roughness"],
                        **{"Coat Weight": float(look["table_coat"])})
    _box("table", (0, 0, -0.025), (L, W, 0), table)
    line = _principled("lines", (0.85, 0.85, 0.85), 0.5)
    eps = 0.0002
    for lo, hi in (((0, 0), (0.02, W)), ((L - 0.02, 0), (L, W)), ((0, 0), (L, 0.02)),
                   ((0, W - 0.02), (L, W)), ((0, W / 2 - 0.0015), (L, W / 2 + 0.0015))):
        _box("line", (lo[0], lo[1], -0.001), (hi[0], hi[1], eps), line)
    dark = _principled("frame", (0.03, 0.03, 0.03), 0.6)
    for x in (0.3, L - 0.3):
        for y in (0.15, W - 0.15):
            _box("leg", (x - 0.025, y - 0.025, fz), (x + 0.025, y + 0.025, -0.025), dark)
    # Net, its tape and posts.
    nh = g["net_height"]
    net = _plane("net", (L / 2, W / 2, nh / 2), (W + 0.305, nh), (math.pi / 2, 0, math.pi / 2),
                 _net_material(look["net_rgb"]))
    net.visible_shadow = True
    tape = _principled("tape", (0.9, 0.9, 0.9), 0.6)
    _box("tape", (L / 2 - 0.001, -0.1525, nh - 0.015), (L / 2 + 0.001, W + 0.1525, nh), tape)
    post = _principled("posts", (0.05, 0.2, 0.05), 0.5)
    for yc in (-0.1525, W + 0.1525):
        _box("post", (L / 2 - 0.0125, yc - 0.0125, -0.05), (L / 2 + 0.0125, yc + 0.0125,
             nh + 0.01), post)
    # The serve machine and, in some halls, an orange storage box.
    lo, hi = g["machine_box"]
    _box("machine", lo, hi, _principled("machine", (0.05, 0.05, 0.055), 0.4))
    _sphere("mouth", (lo[0], (lo[1] + hi[1]) / 2, hi[2] * 0.8), 0.03,
            _principled("mouth", (0.01, 0.01, 0.01), 0.9))
    if look["orange_box"]:
        lo, hi = g["orange_box"]
        _box("orange-box", lo, hi, _principled("orange-box", (0.87, 0.34, 0.05), 0.5))
    # Surround boards with advertising.
    for k, (cx, cy, yaw) in enumerate(look["boards"]):
        tex = _board_texture(rng)
        mat = _textured(f"board{k}", tex, 0.5)
        _plane(f"board{k}", (cx, cy, fz + 0.35), (2.0, 0.7), (math.pi / 2, 0, yaw), mat)
    for k, p in enumerate(look["people"]):
        _person(f"person{k}", p["x"], p["y"], fz, p["height"], p["shirt"], p["skin"],
                p["trousers"])
    # Lights: LED panels overhead, windows, spotlights.
    for k, pnl in enumerate(look["panels"]):
        light = bpy.data.lights.new(f"panel{k}", "AREA")
        light.shape = "RECTANGLE"
        light.size, light.size_y = pnl["size"]
        light.energy = float(pnl["power_w"])
        light.color = tuple(pnl["rgb"])
        ob = bpy.data.objects.new(f"panel{k}", light)
        ob.location = tuple(pnl["xyz"])
        sc.collection.objects.link(ob)
    for k, win in enumerate(look["windows"]):
        mat = _emission(f"window{k}", win["rgb"], win["strength"])
        _plane(f"window{k}", win["centre"], win["size"], win["rot"], mat)
    for k, sp in enumerate(look["spots"]):
        light = bpy.data.lights.new(f"spot{k}", "SPOT")
        light.energy = float(sp["power_w"])
        light.spot_size = math.radians(sp["cone_deg"])
        light.spot_blend = 0.4
        light.shadow_soft_size = 0.05
        ob = bpy.data.objects.new(f"spot{k}", light)
        ob.location = tuple(sp["xyz"])
        d = np.asarray(sp["target"], float) - np.asarray(sp["xyz"], float)
        ob.rotation_mode = "QUATERNION"
        ob.rotation_quaternion = _look_quat(d)
        sc.collection.objects.link(ob)
    # The ball (its poses are keyed per render).
    radius = g["ball_radius"]
    ball = _sphere("ball", (0, 0, -100), radius, _ball_material(look, radius), segments=96)
    ball.rotation_mode = "QUATERNION"
    ball.cycles.motion_steps = 5
    _emission("matte", (1.0, 1.0, 1.0), 1000.0)  # "matte": the silhouette alone (tests)
    cam = bpy.data.cameras.new("camera")
    cam.sensor_fit = "HORIZONTAL"
    cam.sensor_width = 36.0
    cam.clip_start = 0.05
    cam.clip_end = 100.0
    co = bpy.data.objects.new("camera", cam)
    sc.collection.objects.link(co)
    sc.camera = co


def _look_quat(d: np.ndarray) -> Any:
    """The rotation that points an object's −z along d."""
    from mathutils import Vector

    return Vector(tuple(-d / np.linalg.norm(d))).to_track_quat("Z", "Y")


def render(req: dict[str, Any]) -> dict[str, Any]:
    sc = bpy.context.scene
    cam = req["camera"]
    Wp, Hp = int(cam["width"]), int(cam["height"])
    sc.render.resolution_x, sc.render.resolution_y = Wp, Hp
    co = sc.camera
    co.data.lens = float(cam["f_px"]) * 36.0 / Wp
    R = np.asarray(cam["world_from_cam"], float) @ np.diag([1.0, -1.0, -1.0])
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = cam["centre"]
    co.matrix_world = Matrix(M.tolist())
    x0, y0, x1, y1 = (int(v) for v in req["box"])
    # Blender truncates border × size to whole pixels: a hundredth of a pixel
    # more keeps a fraction a hair short of its pixel edge from losing a row
    # (a crop shifted by one pixel).
    e = 0.01
    sc.render.border_min_x, sc.render.border_max_x = (x0 + e) / Wp, (x1 + e) / Wp
    sc.render.border_min_y, sc.render.border_max_y = (Hp - y1 + e) / Hp, (Hp - y0 + e) / Hp
    sc.cycles.samples = int(req["samples"])
    # The hall (a 2–3 Mpx still) is denoised the fast way: at full quality OIDN
    # alone would cost ~28 s of the render on 2 cores.
    fast = req.get("denoise") == "fast"
    sc.cycles.use_denoising = req.get("denoise") != "none"
    sc.cycles.denoising_quality = "FAST" if fast else "HIGH"
    sc.cycles.denoising_prefilter = "FAST" if fast else "ACCURATE"
    ball = bpy.data.objects["ball"]
    ball.material_slots[0].material = bpy.data.materials["matte" if req.get("matte") else "ball"]
    ball.animation_data_clear()
    poses = req.get("ball")
    centre_frame = 100
    if poses:
        n = len(poses)
        prev = None
        for k, p in enumerate(poses):
            frame = centre_frame + ((k / (n - 1) - 0.5) if n > 1 else 0.0)
            q = Quaternion((p[3], p[4], p[5], p[6]))
            if prev is not None and prev.dot(q) < 0:
                q = -q
            prev = q
            ball.location = (p[0], p[1], p[2])
            ball.rotation_quaternion = q
            ball.keyframe_insert("location", frame=frame)
            ball.keyframe_insert("rotation_quaternion", frame=frame)
        for fc in _fcurves(ball):
            for kp in fc.keyframe_points:
                kp.interpolation = "LINEAR"
        turn = float(req.get("turn_deg", 0.0))
        ball.cycles.motion_steps = 6 if turn > 150 else 5 if turn > 40 else 3
    else:
        ball.location = (0.0, 0.0, -100.0)
    sc.render.use_motion_blur = bool(poses and len(poses) > 1)
    sc.frame_set(centre_frame)
    path = os.path.join(tempfile.gettempdir(), f"spinscope-cycles-{os.getpid()}.exr")
    sc.render.filepath = path
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(path)
    w, h = img.size
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    bpy.data.images.remove(img)
    os.unlink(path)
    if (w, h) != (x1 - x0, y1 - y0):  # never a shifted crop
        raise RuntimeError(f"Cycles rendered {w} x {h} pixels for the box {x0},{y0}-{x1},{y1}")
    rgb = px.reshape(h, w, 4)[::-1, :, :3]
    np.save(req["out"], np.ascontiguousarray(rgb))
    return {"ok": True, "size": [w, h]}


def _fcurves(ob: Any) -> list[Any]:
    """F-curves of an object's action (Blender ≥ 4.4 keeps them in layered channelbags)."""
    action = ob.animation_data.action
    out = []
    for layer in action.layers:
        for strip in layer.strips:
            for bag in strip.channelbags:
                out.extend(bag.fcurves)
    return out


def main() -> None:
    reply = os.fdopen(int(sys.argv[-1]), "w", buffering=1)
    for line in sys.stdin:
        if not line.strip():
            continue
        req = json.loads(line)
        try:
            if req["op"] == "scene":
                build_scene(req["geometry"], req["look"])
                out: dict[str, Any] = {"ok": True}
            elif req["op"] == "render":
                out = render(req)
            elif req["op"] == "quit":
                break
            else:
                out = {"ok": False, "error": f"unknown op {req['op']!r}"}
        except Exception as exc:  # reported to the caller, which raises it
            import traceback

            out = {"ok": False, "error": f"{type(exc).__name__}: {exc}",
                   "trace": traceback.format_exc()}
        reply.write(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
