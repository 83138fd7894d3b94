"""Train spinscope's two-stage detector from scratch and export it to ONNX.

    pip install -e '.[train]'      # PyTorch (CPU build is enough)
    python models/train/train.py --out models/spinscope
    python models/train/train.py --out models/myhall --init models/spinscope \\
        --yolo-detect /data/hall/detect --yolo-segment /data/hall/segment

Renders labelled serves with the simulator (cached under ``--cache``), trains
stage 1 (ball heat map) and stage 2 (ball mask + dot / X heat maps) for a wall
clock budget each, measures both on held-out serves with the runtime's own
decoding, and writes ``ball.onnx``, ``markers.onnx``, ``model.json`` (the
runtime's settings plus the validation figures), ``MODEL_CARD.md`` and the
PyTorch weights (``*.pt``, for fine-tuning) into ``--out``.

Real frames in the YOLO dataset layout (``images/`` + ``labels/``; boxes of
class ``ball`` for stage 1, polygons of ball / dot / x for stage 2) are mixed
in with ``--yolo-detect`` / ``--yolo-segment``; see ``yolo_dataset.py``.
Runs on a GPU when PyTorch sees one (nothing requires it), with bfloat16
autocast where the hardware does it natively (``--precision``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))

import simdata
import yolo_dataset
from nets import BallNet, MarkerNet

from spinscope.detect.learned import (
    MARKER_CONF,
    MODEL_FORMAT,
    ViewBackground,
    decode_stage1,
    decode_stage2,
    small_to_cell,
    stage1_input,
)

CROP_OUT = simdata.CROP_SIZE // 2


class Engine:
    """Where and how the nets train: a GPU when PyTorch sees one, else the CPU;
    bfloat16 autocast with channels-last tensors where the hardware does bf16
    natively (CUDA, or AVX512-BF16 / AMX CPUs: 1.5× faster per stage-2 step on
    the 2-core CI machine), float32 elsewhere. Weights stay float32."""

    def __init__(self, precision: str = "auto"):
        self.device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
        native = self.device.type == "cuda" or bool(
            getattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)())
        if precision == "bf16" and not native:
            print("  bf16 asked for but not native here: emulated, probably slower", flush=True)
        self.bf16 = precision == "bf16" or (precision == "auto" and native)

    @property
    def label(self) -> str:
        return f"{self.device.type}, {'bfloat16 autocast' if self.bf16 else 'float32'}"

    def net(self, net: torch.nn.Module) -> torch.nn.Module:
        return net.to(self.device, memory_format=torch.channels_last)

    def tensor(self, x: np.ndarray) -> torch.Tensor:
        t = torch.from_numpy(np.ascontiguousarray(x)).to(self.device)
        return t.contiguous(memory_format=torch.channels_last) if t.ndim == 4 else t

    def autocast(self) -> Any:
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.bf16)


def to_cpu(net: torch.nn.Module) -> torch.nn.Module:
    """Back to a plain float32 CPU module (validation, export, saving)."""
    return net.to("cpu", memory_format=torch.contiguous_format).float().eval()


# ---------------------------------------------------------------------------
# Targets


def focal_loss(logits: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None = None
               ) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss on a Gaussian target."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.ge(0.99).float()
    neg = 1.0 - pos
    lp = -torch.log(p) * (1 - p) ** 2 * pos
    ln = -torch.log(1 - p) * p**2 * (1 - target) ** 4 * neg
    if weight is not None:
        lp, ln = lp * weight, ln * weight
    n = pos.sum().clamp(min=1.0)
    return (lp.sum() + ln.sum()) / n


def gaussian(xs: torch.Tensor, ys: torch.Tensor, cx: torch.Tensor, cy: torch.Tensor,
             sigma: torch.Tensor | float) -> torch.Tensor:
    g = torch.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (2 * torch.as_tensor(sigma) ** 2))
    # The nearest cell is exactly 1 (the focal loss's positive).
    ix, iy = torch.floor(cx + 0.5), torch.floor(cy + 0.5)
    return torch.where((xs == ix) & (ys == iy), torch.ones_like(g), g)


def stage2_targets(lab: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Mask target (B,1,s,s), heat targets (B,2,s,s) and heat weights (B,2,1,1)
    from crop labels [has, u, v, r, dot_state, du, dv, x_state, xu, xv]."""
    s = CROP_OUT
    stride = simdata.CROP_SIZE / s
    ys, xs = torch.meshgrid(torch.arange(s, dtype=torch.float32),
                            torch.arange(s, dtype=torch.float32), indexing="ij")
    xs, ys = xs[None], ys[None]

    def cell(v: torch.Tensor) -> torch.Tensor:  # crop px → output-cell coordinate
        return ((v + 0.5) / stride - 0.5)[:, None, None]

    has = lab[:, 0][:, None, None]
    d = torch.sqrt((xs - cell(lab[:, 1])) ** 2 + (ys - cell(lab[:, 2])) ** 2)
    mask = (lab[:, 3][:, None, None] / stride - d + 0.5).clamp(0, 1) * has
    heats, weights = [], []
    for k in (4, 7):
        state = lab[:, k]
        g = gaussian(xs, ys, cell(lab[:, k + 1]), cell(lab[:, k + 2]), 1.0)
        heats.append(g * (state > 0).float()[:, None, None] * has)
        weights.append(((state >= 0) | (has[:, 0, 0] == 0)).float())
    return (mask[:, None], torch.stack(heats, 1),
            torch.stack(weights, 1)[:, :, None, None])


def stage1_targets(lab: np.ndarray, shape: tuple[int, int]) -> dict[str, np.ndarray]:
    """Heat (h2, w2), the positive cell and its offset / log-radius targets."""
    h2, w2 = shape
    heat = np.zeros((h2, w2), np.float32)
    reg = np.zeros(4, np.float32)  # cell x, cell y, offset x, offset y (then log r)
    if lab[0] > 0:
        sx = (lab[1] + 0.5) / simdata.DOWNSCALE - 0.5
        sy = (lab[2] + 0.5) / simdata.DOWNSCALE - 0.5
        kx, ox = small_to_cell(sx)
        ky, oy = small_to_cell(sy)
        if 0 <= kx < w2 and 0 <= ky < h2:
            ys, xs = np.mgrid[0:h2, 0:w2]
            sigma = max(0.7, lab[3] / (2 * simdata.DOWNSCALE) / 2)
            heat = np.exp(-((xs - kx - ox + 0.5) ** 2 + (ys - ky - oy + 0.5) ** 2)
                          / (2 * sigma**2)).astype(np.float32)
            heat[ky, kx] = 1.0
            reg = np.array([kx, ky, ox, oy], np.float32)
        else:
            lab = np.zeros(4, np.float32)
    return {"heat": heat, "reg": reg, "logr": np.float32(math.log(max(lab[3], 1.0))),
            "has": np.float32(lab[0] > 0)}


# ---------------------------------------------------------------------------
# Augmentation (numpy, per batch)


def augment_crops(x: np.ndarray, lab: np.ndarray, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray]:
    x = x.astype(np.float32) / 255.0
    lab = lab.copy()
    S = simdata.CROP_SIZE
    for i in range(len(x)):
        if rng.random() < 0.5:  # horizontal flip
            x[i] = x[i][:, ::-1]
            for k in (1, 5, 8):
                lab[i, k] = S - 1 - lab[i, k]
        if rng.random() < 0.3:  # extra motion blur, centred (labels stay)
            n = int(rng.integers(2, 8))
            ker = np.zeros((2 * n + 1, 2 * n + 1), np.float32)
            a = rng.uniform(0, math.pi)
            for t in np.linspace(-n, n, 4 * n + 1):
                ker[int(round(n + t * math.sin(a))), int(round(n + t * math.cos(a)))] = 1
            x[i] = cv2.filter2D(x[i], -1, ker / ker.sum(), borderType=cv2.BORDER_REPLICATE)
        gain = rng.uniform(0.6, 1.4) * rng.uniform(0.9, 1.1, 3)
        x[i] = x[i] * gain + rng.uniform(-0.06, 0.06)
        if rng.random() < 0.5:
            x[i] += rng.normal(0, rng.uniform(0.0, 0.03), x[i].shape)
    return np.clip(x, 0, 1).transpose(0, 3, 1, 2).copy(), lab


# ---------------------------------------------------------------------------
# Training


def apply(net: torch.nn.Module, opt: torch.optim.Optimizer, loss: torch.Tensor) -> float:
    """One optimiser step with the gradient norm clipped; a batch whose loss or
    gradients are not finite is skipped, so one bad batch cannot turn the
    weights into NaN (it did once, in bf16, late in a stage-1 run)."""
    opt.zero_grad()
    if not torch.isfinite(loss):
        return math.nan
    loss.backward()
    norm = torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
    if not torch.isfinite(norm):
        opt.zero_grad()
        return math.nan
    opt.step()
    return float(loss.detach())


def run_budget(net: torch.nn.Module, opt: torch.optim.Optimizer, step: Any, minutes: float,
               name: str, lr: float = 3e-3) -> tuple[int, float]:
    """Train with ``step()`` (one batch, returns its loss) for ``minutes`` of wall
    clock, the learning rate on a cosine from ``lr`` to 0; returns (steps, seconds)."""
    def scheduled(frac: float) -> float:
        for g in opt.param_groups:
            g["lr"] = lr * 0.5 * (1 + math.cos(math.pi * min(frac, 1.0)))
        return float(step())

    net.train()
    steps = budget_steps(scheduled, minutes)
    t0 = time.perf_counter()
    skipped = 0
    for k in range(steps):
        loss = scheduled(k / steps)
        skipped += not math.isfinite(loss)
        if k % 100 == 0:
            print(f"  {name} step {k}/{steps} loss {loss:.4f} "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)
    if skipped:
        print(f"  {name}: {skipped} batches skipped (non-finite loss or gradient)", flush=True)
    if not all(torch.isfinite(p).all() for p in net.parameters()):
        raise SystemExit(f"{name}: the weights are no longer finite; train again with "
                         f"--precision fp32")
    net.eval()
    return steps, round(time.perf_counter() - t0, 1)


def budget_steps(step: Any, minutes: float, probe: int = 6) -> int:
    """Steps that fit ``minutes`` of wall clock, from a few timed steps."""
    t0 = time.perf_counter()
    for _ in range(probe):
        step(0.0)
    dt = (time.perf_counter() - t0) / probe
    return max(10, int(minutes * 60 / dt))


def train_stage2(data: dict[str, np.ndarray], minutes: float, init: Path | None,
                 engine: Engine, batch: int = 48, seed: int = 0, lr: float = 3e-3
                 ) -> tuple[MarkerNet, dict[str, Any]]:
    rng = np.random.default_rng(seed)
    net = MarkerNet()
    if init is not None and (init / "markers.pt").exists():
        net.load_state_dict(torch.load(init / "markers.pt"))
    engine.net(net)
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-4)
    crops, labs = data["s2_crop"], data["s2_lab"]
    n = len(labs)

    def step() -> float:
        idx = rng.integers(0, n, batch)
        x, lab = augment_crops(crops[idx], labs[idx], rng)
        xt, lt = engine.tensor(x), engine.tensor(lab)
        with engine.autocast():
            out = net(xt)
        out = out.float()
        mask, heat, w = stage2_targets(lt)
        loss = F.binary_cross_entropy_with_logits(out[:, :1], mask) * 4.0 + \
            focal_loss(out[:, 1:], heat, w.expand_as(heat))
        return apply(net, opt, loss)

    steps, seconds = run_budget(net, opt, step, minutes, "stage 2", lr)
    return to_cpu(net), {"steps": steps, "batch": batch, "samples": n, "seconds": seconds,
                         "lr": lr, "initialised_from": str(init) if init else None,
                         "engine": engine.label}


def train_stage1(data: dict[str, np.ndarray], minutes: float, init: Path | None,
                 engine: Engine, batch: int = 8, seed: int = 1, lr: float = 3e-3
                 ) -> tuple[BallNet, dict[str, Any]]:
    rng = np.random.default_rng(seed)
    net = BallNet()
    if init is not None and (init / "ball.pt").exists():
        net.load_state_dict(torch.load(init / "ball.pt"))
    engine.net(net)
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-4)
    n = len(data["s1_lab"])
    inputs = build_stage1_inputs(data)
    H8, W8 = inputs.shape[2:]
    h2, w2 = H8 // 2, W8 // 2
    targets = [stage1_targets(data["s1_lab"][i], (h2, w2)) for i in range(n)]

    def step() -> float:
        idx = rng.integers(0, n, batch)
        x = inputs[idx].astype(np.float32)
        heat = np.stack([targets[i]["heat"] for i in idx])
        reg = np.stack([targets[i]["reg"] for i in idx])
        logr = np.array([targets[i]["logr"] for i in idx], np.float32)
        has = np.array([targets[i]["has"] for i in idx], np.float32)
        for j in range(batch):
            x[j, :3] = x[j, :3] * rng.uniform(0.7, 1.3) + rng.uniform(-0.05, 0.05)
            if rng.random() < 0.5:  # horizontal flip (the valid width is all of W8)
                x[j] = x[j][:, :, ::-1]
                heat[j] = heat[j][:, ::-1]
                if has[j]:
                    # cell k, offset o ↔ coordinate c = k + o; mirrored c' = w2 − c
                    c = w2 - (reg[j, 0] + reg[j, 2])
                    reg[j, 0], reg[j, 2] = math.floor(c), c - math.floor(c)
                    heat[j] = np.where(heat[j] >= 0.999, 0.99, heat[j])
                    heat[j, int(reg[j, 1]), int(reg[j, 0])] = 1.0
        with engine.autocast():
            out = net(engine.tensor(x))
        out = out.float()
        loss = focal_loss(out[:, 0], engine.tensor(heat))
        if has.any():
            sel = np.nonzero(has)[0]
            ky, kx = reg[sel, 1].astype(int), reg[sel, 0].astype(int)
            o = out[engine.tensor(sel), :, engine.tensor(ky), engine.tensor(kx)]
            loss = loss + F.l1_loss(o[:, 1], engine.tensor(reg[sel, 2])) + \
                F.l1_loss(o[:, 2], engine.tensor(reg[sel, 3])) + \
                F.l1_loss(o[:, 3], engine.tensor(logr[sel]))
        return apply(net, opt, loss)

    steps, seconds = run_budget(net, opt, step, minutes, "stage 1", lr)
    return to_cpu(net), {"steps": steps, "batch": batch, "samples": n, "seconds": seconds,
                         "lr": lr, "engine": engine.label}


def build_stage1_inputs(data: dict[str, np.ndarray]) -> np.ndarray:
    xs = [stage1_input(data["s1_small"][i],
                       ViewBackground(data["s1_bg"][i].astype(np.float32), data["s1_mean"][i]))
          for i in range(len(data["s1_lab"]))]
    return np.stack(xs).astype(np.float16)


# ---------------------------------------------------------------------------
# Validation with the runtime's decoding


def validate_stage2(net: MarkerNet, data: dict[str, np.ndarray]) -> dict[str, float]:
    labs = data["s2_lab"]
    x = data["s2_crop"].astype(np.float32).transpose(0, 3, 1, 2) / 255.0
    with torch.no_grad():
        out = torch.cat([net(torch.from_numpy(x[i:i + 256])) for i in range(0, len(x), 256)])
    out_np = out.numpy()
    ident = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    ball_err, found, false_ball = [], 0, 0
    mk_err: dict[str, list[float]] = {"dot": [], "x": []}
    mk_found = {"dot": [0, 0], "x": [0, 0]}
    for o, lab in zip(out_np, labs, strict=True):
        f = decode_stage2(o, ident, simdata.CROP_SIZE)
        if f.ball is not None and f.ball[3] < 0.3:  # the runtime's acceptance (conf)
            f = replace(f, ball=None)
        if lab[0] == 0:
            false_ball += f.ball is not None
            continue
        if f.ball is None:
            continue
        found += 1
        ball_err.append(math.hypot(f.ball[0] - lab[1], f.ball[1] - lab[2]) / (
            lab[3] / max(lab[3], 1e-6)))
        for k, kind in ((4, "dot"), (7, "x")):
            if lab[k] > 0:
                mk_found[kind][1] += 1
                m = [mm for mm in f.markers if mm[0] == kind]
                e = math.hypot(m[0][1] - lab[k + 1], m[0][2] - lab[k + 2]) if m else math.inf
                if e <= 0.5 * lab[3]:  # as bench/detection.py: within half a ball radius
                    mk_found[kind][0] += 1
                    mk_err[kind].append(e)
    pos = int((labs[:, 0] > 0).sum())
    neg = len(labs) - pos
    all_mk = mk_err["dot"] + mk_err["x"]
    return {"crops": len(labs), "ball_found_pct": 100 * found / max(pos, 1),
            "false_ball_pct": 100 * false_ball / max(neg, 1),
            "ball_err_crop_px_median": float(np.median(ball_err)) if ball_err else math.nan,
            "dot_found_pct": 100 * mk_found["dot"][0] / max(mk_found["dot"][1], 1),
            "x_found_pct": 100 * mk_found["x"][0] / max(mk_found["x"][1], 1),
            "marker_err_crop_px_median": float(np.median(all_mk)) if all_mk else math.nan}


def validate_stage1(net: BallNet, data: dict[str, np.ndarray]) -> dict[str, float]:
    inputs = build_stage1_inputs(data).astype(np.float32)
    labs = data["s1_lab"]
    errs, found, false = [], 0, 0
    for i in range(len(labs)):
        with torch.no_grad():
            out = net(torch.from_numpy(inputs[i:i + 1]))[0].numpy()
        c = decode_stage1(out, simdata.DOWNSCALE, 0.3, 3, data["s1_small"][i].shape[:2])
        if labs[i, 0] > 0:
            d = [math.hypot(u - labs[i, 1], v - labs[i, 2]) for u, v, _r, _s in c]
            hit = [e for e in d if e < max(labs[i, 3], 4.0)]
            found += bool(hit)
            if hit:
                errs.append(min(hit))
            false += len(c) - bool(hit)
        else:
            false += len(c)
    pos = int((labs[:, 0] > 0).sum())
    return {"frames": len(labs), "ball_found_pct": 100 * found / max(pos, 1),
            "centre_err_px_median": float(np.median(errs)) if errs else math.nan,
            "false_candidates_per_frame": false / len(labs)}


# ---------------------------------------------------------------------------


def export(net: torch.nn.Module, path: Path, shape: tuple[int, ...], in_name: str,
           out_name: str, dynamic_hw: bool) -> None:
    axes: dict[int, str] = {0: "batch"}
    if dynamic_hw:
        axes.update({2: "height", 3: "width"})
    torch.onnx.export(net, (torch.zeros(shape),), str(path), input_names=[in_name],
                      output_names=[out_name], dynamic_axes={in_name: axes, out_name: axes},
                      opset_version=17, dynamo=False)


def extra_serves(train: dict[str, Any], val: dict[str, Any], cache: Path, first: int,
                 count: int, workers: int, what: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """Render (or reuse) ``count`` serves from seed ``first`` and add them, one
    in eight held out."""
    print(f"rendering {count} {what} …", flush=True)
    simdata.build_dataset(cache, count, workers=workers, first_seed=first)
    n = count - max(1, count // 8)
    train = yolo_dataset.merge(train, simdata.load_dataset(cache, range(first, first + n)))
    val = yolo_dataset.merge(val, simdata.load_dataset(cache, range(first + n, first + count)))
    return train, val


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n\n", 1)[1])
    ap.add_argument("--out", type=Path, default=Path("models/spinscope"))
    ap.add_argument("--cache", type=Path, default=Path("sessions/train-cache"),
                    help="where rendered training serves are kept (reruns reuse them)")
    ap.add_argument("--serves", type=int, default=56,
                    help="serves of spinscope's renderer to render (0: none, e.g. to train on "
                         "Cycles alone and measure the gap to spinscope's renderer)")
    ap.add_argument("--val-serves", type=int, default=6, help="of those, held out")
    ap.add_argument("--long-serves", type=int, default=0,
                    help="extra serves at 2.5–3.5 ms exposure and 80–200 rps (the markers' "
                         "hardest case); one in eight held out")
    ap.add_argument("--cycles-serves", type=int, default=0,
                    help="extra serves rendered by Cycles (Blender's path tracer, `make cycles`) "
                         "in six training halls; one in eight held out")
    ap.add_argument("--minutes1", type=float, default=6.0, help="stage-1 training budget")
    ap.add_argument("--minutes2", type=float, default=17.0, help="stage-2 training budget")
    ap.add_argument("--lr", type=float, default=3e-3,
                    help="peak learning rate (cosine to 0); ~1e-3 suits fine-tuning with --init")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--precision", choices=["auto", "fp32", "bf16"], default="auto",
                    help="auto: bfloat16 autocast where the GPU/CPU does it natively")
    ap.add_argument("--init", type=Path, default=None,
                    help="start from the *.pt weights in this model folder (fine-tuning)")
    ap.add_argument("--only", choices=["1", "2"], default=None,
                    help="train only this stage; the other is taken from --init as it is")
    ap.add_argument("--yolo-detect", type=Path, action="append", default=[],
                    help="YOLO-layout folder of real frames with ball boxes (stage 1)")
    ap.add_argument("--yolo-segment", type=Path, action="append", default=[],
                    help="YOLO-layout folder of real frames with ball/dot/x polygons "
                         "(stage 2)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.workers)
    engine = Engine(args.precision)
    print(f"training on {engine.label}", flush=True)
    t_start = time.perf_counter()

    train: dict[str, Any] = {}
    val: dict[str, Any] = {}
    if args.serves:  # 0: none of spinscope's renderer (e.g. Cycles alone, for the gap)
        if not 0 < args.val_serves < args.serves:
            ap.error(f"--val-serves must be between 1 and {args.serves - 1} (of --serves "
                     f"{args.serves}), got {args.val_serves}")
        print(f"rendering {args.serves} simulated serves into {args.cache} …", flush=True)
        simdata.build_dataset(args.cache, args.serves, workers=args.workers)
        n_train = args.serves - args.val_serves
        train = simdata.load_dataset(args.cache, range(0, n_train))
        val = simdata.load_dataset(args.cache, range(n_train, args.serves))
    elif not args.cycles_serves:
        ap.error("nothing to train on: give --serves or --cycles-serves")
    if args.long_serves:
        train, val = extra_serves(train, val, args.cache, simdata.LONG_SEED0, args.long_serves,
                                  args.workers, "long-exposure serves")
    if args.cycles_serves:
        train, val = extra_serves(train, val, args.cache, simdata.CYCLES_SEED0,
                                  args.cycles_serves, args.workers, "serves with Cycles")
    for folder in args.yolo_detect:
        train = yolo_dataset.merge(train, yolo_dataset.load_detect(folder))
    for folder in args.yolo_segment:
        train = yolo_dataset.merge(train, yolo_dataset.load_segment(folder))
    t_data = time.perf_counter() - t_start
    print(f"data: {len(train['s1_lab'])} frames / {len(train['s2_lab'])} crops for training, "
          f"{len(val['s1_lab'])} / {len(val['s2_lab'])} held out ({t_data:.0f} s)", flush=True)

    old = json.loads((args.init / "model.json").read_text()) if args.only else {}
    if args.only and not args.init:
        ap.error("--only needs --init (where the other stage comes from)")
    if args.only != "1":
        net2, info2 = train_stage2(train, args.minutes2, args.init, engine, lr=args.lr)
    else:
        net2 = MarkerNet()
        net2.load_state_dict(torch.load(args.init / "markers.pt"))
        net2.eval()
        info2 = {k: v for k, v in old["stage2"].items() if k != "held_out"}
    v2 = validate_stage2(net2, val)
    print(f"stage 2 held out: {v2}", flush=True)
    if args.only != "2":
        net1, info1 = train_stage1(train, args.minutes1, args.init, engine, lr=args.lr)
    else:
        net1 = BallNet()
        net1.load_state_dict(torch.load(args.init / "ball.pt"))
        net1.eval()
        info1 = {k: v for k, v in old["stage1"].items() if k != "held_out"}
    v1 = validate_stage1(net1, val)
    print(f"stage 1 held out: {v1}", flush=True)

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    export(net1, out / "ball.onnx", (1, 6, 272, 360), "frames", "heat", True)
    export(net2, out / "markers.onnx", (1, 3, simdata.CROP_SIZE, simdata.CROP_SIZE),
           "crops", "maps", False)
    torch.save(net1.state_dict(), out / "ball.pt")
    torch.save(net2.state_dict(), out / "markers.pt")
    card = {
        "format": MODEL_FORMAT, "downscale": simdata.DOWNSCALE,
        "crop_size": simdata.CROP_SIZE, "crop_scale": simdata.CROP_SCALE,
        "marker_conf": MARKER_CONF,
        "trained": time.strftime("%Y-%m-%d"), "torch": torch.__version__,
        "data": {"simulated_serves": args.serves, "held_out_serves": args.val_serves,
                 "long_exposure_serves": args.long_serves,
                 "cycles_serves": args.cycles_serves,
                 "yolo_detect": [str(p) for p in args.yolo_detect],
                 "yolo_segment": [str(p) for p in args.yolo_segment],
                 "train_frames": int(len(train["s1_lab"])),
                 "train_crops": int(len(train["s2_lab"]))},
        "stage1": {**info1, "held_out": v1}, "stage2": {**info2, "held_out": v2},
        "total_seconds": round(time.perf_counter() - t_start, 1),
    }
    (out / "model.json").write_text(json.dumps(card, indent=2) + "\n")
    (out / "MODEL_CARD.md").write_text(model_card(card))
    print(f"wrote {out} in {card['total_seconds']:.0f} s")
    return 0


def model_card(c: dict[str, Any]) -> str:
    d, s1, s2 = c["data"], c["stage1"], c["stage2"]
    v1, v2 = s1["held_out"], s2["held_out"]
    return f"""# spinscope learned detector — model card

Trained {c['trained']} with PyTorch {c['torch']} by `models/train/train.py`
in {c['total_seconds'] / 60:.1f} min (data rendering included).

## Data
- {d['simulated_serves']} simulated serves, each in its own random hall (ball colour orange or
  white, markers 6–12 mm, exposure 0.5–3.5 ms, flicker 0–40 %, read noise 0.8–5 DN,
  Bayer, JPEG 70–95, a walking person, an orange box, brightness 0.55–1.35, near and
  far rig), {d['held_out_serves']} of them held out for the figures below.
- Training: {d['train_frames']} frames (stage 1), {d['train_crops']} crops (stage 2).
  Real YOLO-layout data: {d['yolo_detect'] or 'none'} / {d['yolo_segment'] or 'none'}.
- Augmentation: horizontal flips, brightness / contrast / colour gain, noise, extra
  motion blur of random length and direction (stage 2), crop position and scale jitter.

## Stage 1 — `ball.onnx` (BallNet, input [B, 6, H, W])
{s1['steps']} steps of batch {s1['batch']} ({s1['seconds']:.0f} s,
{s1.get('engine', 'cpu, float32')}).
Held out: ball found {v1['ball_found_pct']:.1f} %, centre error median
{v1['centre_err_px_median']:.2f} px (before stage 2), {v1['false_candidates_per_frame']:.3f}
false candidates per frame (stage 2 rejects most of them).

## Stage 2 — `markers.onnx` (MarkerNet, input [B, 3, 128, 128])
{s2['steps']} steps of batch {s2['batch']} ({s2['seconds']:.0f} s,
{s2.get('engine', 'cpu, float32')}).
Held out (crop pixels): ball found {v2['ball_found_pct']:.1f} %, false ball
{v2['false_ball_pct']:.1f} % of empty crops, centre error median
{v2['ball_err_crop_px_median']:.2f}; dot found {v2['dot_found_pct']:.1f} %, X found
{v2['x_found_pct']:.1f} % where facing the camera (within half a ball radius, at the
marker threshold {c['marker_conf']}), marker error median
{v2['marker_err_crop_px_median']:.2f}.

Frame-level figures (both stages, tracking): `python bench/detection.py`.

## Limits
Trained on simulated footage only unless real data is listed above; fine-tune on
your own hall with `--init` and `--yolo-*` before trusting it there.
"""


if __name__ == "__main__":
    raise SystemExit(main())
