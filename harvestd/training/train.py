"""Train the apple detector from scratch on the CPU, then export it to ONNX.

    python -m harvestd.training.train [--data DIR] [--out DIR] [--steps N] ...

Data: ``train.txt`` of AppleBBCH81 (photo-disjoint from ``val.txt``, which only validates) and,
optionally, labelled frames of the simulator's camera. Recipe: random crops at the inference
scale with scale jitter, flips, colour jitter and 2x2 mosaics; TTFNet targets (a Gaussian
heatmap with focal loss, GIoU box loss spread over the centre region of each box); AdamW with a
linear warm-up and a cosine decay; an exponential moving average (EMA) of the weights, which is
what is validated, checkpointed and exported.

Writes into ``--out``: ``log.jsonl`` (one line per logged step and per validation),
``checkpoint.pt`` (every validation, so a cut-off run leaves a usable model),
``apple_detector.onnx`` (the EMA weights, every validation and at the end), ``curves.png``.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import random
import sys
import time
import warnings
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch

from harvestd.perception.evaluate import average_precision, counted_matches, pr_curve
from harvestd.perception.learned import decode, prepare
from harvestd.training import data
from harvestd.training.model import AppleNet, distances_to_boxes

REPO = Path(__file__).resolve().parents[2]
DATA = REPO.parent / "shared" / "data" / "applebbch81"
MIN_SIDE_PX = 30.0


def focal_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss, per positive."""
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = target.ge(0.999).float()
    neg = 1.0 - pos
    pos_loss = -torch.log(p) * (1 - p) ** 2 * pos
    neg_loss = -torch.log(1 - p) * p**2 * (1 - target) ** 4 * neg
    return (pos_loss.sum() + neg_loss.sum()) / pos.sum().clamp(min=1.0)


def giou_loss(pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """1 - GIoU of boxes (B, 4, h, w), weighted per position."""
    sel = weight > 0
    if not bool(sel.any()):
        return pred.sum() * 0.0
    p = pred.permute(0, 2, 3, 1)[sel]
    t = target.permute(0, 2, 3, 1)[sel]
    w = weight[sel]
    px0, py0, px1, py1 = p.unbind(1)
    tx0, ty0, tx1, ty1 = t.unbind(1)
    pa = (px1 - px0).clamp(min=0) * (py1 - py0).clamp(min=0)
    ta = (tx1 - tx0) * (ty1 - ty0)
    iw = (torch.min(px1, tx1) - torch.max(px0, tx0)).clamp(min=0)
    ih = (torch.min(py1, ty1) - torch.max(py0, ty0)).clamp(min=0)
    inter = iw * ih
    union = pa + ta - inter + 1e-6
    cw = torch.max(px1, tx1) - torch.min(px0, tx0)
    ch = torch.max(py1, ty1) - torch.min(py0, ty0)
    hull = cw * ch + 1e-6
    giou = inter / union - (hull - union) / hull
    return ((1 - giou) * w).sum() / (w.sum() + 1e-6)


class Ema:
    """Exponential moving average of the weights, decay ramped up over the first steps."""

    def __init__(self, model: torch.nn.Module, decay: float = 0.9995, ramp: float = 400.0):
        self.module = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)
        self.decay, self.ramp, self.updates = decay, ramp, 0

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.ramp))
        msd = model.state_dict()
        for k, v in self.module.state_dict().items():
            if v.dtype.is_floating_point:
                v.mul_(d).add_(msd[k].detach(), alpha=1 - d)
            else:
                v.copy_(msd[k])


def batch(
    real: data.Images,
    synthetic: data.Images | None,
    rng: np.random.Generator,
    recipe: data.Recipe,
    size: int,
) -> tuple[torch.Tensor, ...]:
    images, heats, boxes, weights = [], [], [], []
    for _ in range(size):
        rgb, b = data.sample(real, synthetic, rng, recipe)
        h, t, w = data.targets(b, recipe.size)
        images.append(rgb.transpose(2, 0, 1))
        heats.append(h)
        boxes.append(t)
        weights.append(w)
    x = torch.from_numpy(np.stack(images)).float().contiguous(memory_format=torch.channels_last)
    return (
        x,
        torch.from_numpy(np.stack(heats)),
        torch.from_numpy(np.stack(boxes)),
        torch.from_numpy(np.stack(weights)),
    )


@torch.no_grad()
def validate(
    model: torch.nn.Module, val: data.Images, scale: float, nms_iou: float
) -> dict[str, Any]:
    """Recall, precision and F1 at a few thresholds and AP50 on the validation tiles (IoU 0.5,
    apples at least 30 px on their short side)."""
    model.eval()
    scored: list[tuple[float, bool]] = []
    n_truth = 0
    for rgb, truth in zip(val.pixels, val.boxes, strict=True):
        image, sx, sy = prepare(rgb, scale)
        heat, boxes = model(torch.from_numpy(image).contiguous(memory_format=torch.channels_last))
        found, scores = decode(heat.numpy(), boxes.numpy(), 0.05, nms_iou)
        found = np.divide(found, np.array([sx, sy, sx, sy], dtype=np.float32))
        flags, n = counted_matches(
            [tuple(b) for b in found.tolist()], [tuple(t) for t in truth.tolist()], MIN_SIDE_PX
        )
        n_truth += n
        scored += [(float(s), f) for s, f in zip(scores, flags, strict=True) if f is not None]
    precision, recall, thresholds = pr_curve(scored, n_truth)
    out: dict[str, Any] = {"ap50": average_precision(precision, recall), "apples": n_truth}
    for thr in (0.2, 0.3, 0.4, 0.5):
        k = sum(1 for t in thresholds if t >= thr)
        p = precision[k - 1] if k else 0.0
        r = recall[k - 1] if k else 0.0
        out[f"at_{thr}"] = {"precision": p, "recall": r, "f1": 2 * p * r / (p + r) if p + r else 0}
    return out


def export(model: torch.nn.Module, path: Path, size: int = 480) -> None:
    """The model as ONNX (input ``image`` (1, 3, H, W), outputs ``heat``, ``boxes``; H and W
    dynamic). Written beside, then moved, so a reader never sees half a file."""
    model = copy.deepcopy(model).float().eval()
    tmp = path.with_suffix(".tmp")
    with warnings.catch_warnings():
        # The TorchScript exporter (dynamo=False) is deprecated in favour of torch.export,
        # which this graph does not need; it warns on every call.
        warnings.simplefilter("ignore")
        _export(model, tmp, size)
    tmp.replace(path)


def _export(model: torch.nn.Module, tmp: Path, size: int) -> None:
    torch.onnx.export(
        model,
        (torch.zeros(1, 3, size, size),),
        str(tmp),
        dynamo=False,
        input_names=["image"],
        output_names=["heat", "boxes"],
        dynamic_axes={"image": {2: "height", 3: "width"}},
        opset_version=17,
    )


def plot_curves(log: Path, out: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    steps = [r for r in rows if r["kind"] == "step"]
    vals = [r for r in rows if r["kind"] == "val"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    a.plot([r["step"] for r in steps], [r["loss_heat"] for r in steps], label="heatmap (focal)")
    a.plot([r["step"] for r in steps], [r["loss_box"] for r in steps], label="box (GIoU, x5)")
    a.set_xlabel("step")
    a.set_ylabel("training loss")
    a.set_yscale("log")
    a.legend()
    for key, label in (("ap50", "AP50"),):
        b.plot([r["step"] for r in vals], [r[key] for r in vals], "o-", label=label)
    for thr in (0.3, 0.4):
        b.plot(
            [r["step"] for r in vals],
            [r[f"at_{thr}"]["recall"] for r in vals],
            label=f"recall @{thr}",
        )
        b.plot(
            [r["step"] for r in vals],
            [r[f"at_{thr}"]["precision"] for r in vals],
            "--",
            label=f"precision @{thr}",
        )
    b.set_xlabel("step")
    b.set_ylabel("val.txt, IoU 0.5, >= 30 px")
    b.set_ylim(0, 1)
    b.grid(alpha=0.3)
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="Train the apple detector (CPU, from scratch).")
    p.add_argument("--data", type=Path, default=DATA, help="AppleBBCH81 directory")
    p.add_argument("--out", type=Path, default=REPO / "build" / "detector")
    p.add_argument("--steps", type=int, default=4000, help="optimiser steps")
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--size", type=int, default=320, help="training crop side, pixels")
    p.add_argument("--scale", type=float, default=0.75, help="model pixels per image pixel")
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--weight-decay", type=float, default=5e-4)
    p.add_argument("--warmup", type=int, default=150, help="steps of linear warm-up")
    p.add_argument("--synthetic", type=int, default=120, help="simulator frames (0: none)")
    p.add_argument("--eval-every", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--limit", type=int, default=0, help="only the first N train/val tiles")
    p.add_argument(
        "--minutes",
        type=float,
        default=0.0,
        help="train for this long instead: the cosine schedule runs over wall time and training "
        "stops when it ends (--steps is then only an upper bound)",
    )
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    torch.set_num_threads(args.threads)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    log_path = args.out / "log.jsonl"
    log = log_path.open("w")
    start = time.monotonic()

    def emit(row: dict[str, Any]) -> None:
        row["elapsed_s"] = round(time.monotonic() - start, 1)
        log.write(json.dumps(row) + "\n")
        log.flush()
        print(json.dumps(row), flush=True)

    real = data.read_split(args.data, "train.txt", args.limit)
    val = data.read_split(args.data, "val.txt", args.limit)
    synthetic = (
        data.render_synthetic(args.synthetic, 10_000 + args.seed) if args.synthetic else None
    )
    recipe = data.Recipe(size=args.size, scale=args.scale)
    emit(
        {
            "kind": "start",
            "args": {k: str(v) for k, v in vars(args).items()},
            "recipe": {k: getattr(recipe, k) for k in recipe.__slots__},
            "train_tiles": len(real.pixels),
            "val_tiles": len(val.pixels),
            "synthetic_frames": 0 if synthetic is None else len(synthetic.pixels),
            "torch": torch.__version__,
        }
    )
    model = AppleNet()
    model = cast(Any, model).to(memory_format=torch.channels_last)
    ema = Ema(model)
    decay: list[torch.nn.Parameter] = []
    no_decay: list[torch.nn.Parameter] = []
    for p in model.parameters():
        (no_decay if p.ndim <= 1 else decay).append(p)
    opt = torch.optim.AdamW(
        [
            {"params": decay, "weight_decay": args.weight_decay},
            {"params": no_decay, "weight_decay": 0.0},
        ],
        lr=args.lr,
    )

    budget_s = 60.0 * args.minutes
    warm_s = 0.0

    def progress(step: int) -> float:
        """How far through the cosine: by steps, or by wall time after the warm-up."""
        if budget_s:
            return (time.monotonic() - start - warm_s) / max(1.0, budget_s - warm_s)
        return float((step - args.warmup) / max(1, args.steps - args.warmup))

    def lr_at(step: int) -> float:
        if step < args.warmup:
            return float(args.lr * (step + 1) / args.warmup)
        t = progress(step)
        return float(args.lr) * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * min(t, 1.0))))

    def checkpoint(step: int) -> None:
        torch.save(
            {"step": step, "model": model.state_dict(), "ema": ema.module.state_dict()},
            args.out / "checkpoint.pt",
        )
        export(ema.module, args.out / "apple_detector.onnx")

    running: dict[str, float] = {}
    step = 0
    for step in range(1, args.steps + 1):
        if step == args.warmup + 1:
            warm_s = time.monotonic() - start
        for group in opt.param_groups:
            group["lr"] = lr_at(step - 1)
        model.train()
        x, heat_t, box_t, weight = batch(real, synthetic, rng, recipe, args.batch)
        logits, ltrb = model.raw(x)
        loss_heat = focal_loss(logits, heat_t)
        loss_box = 5.0 * giou_loss(distances_to_boxes(ltrb), box_t, weight)
        loss = loss_heat + loss_box
        opt.zero_grad(set_to_none=True)
        torch.autograd.backward(loss)
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
        ema.update(model)
        for k, v in (("loss_heat", loss_heat), ("loss_box", loss_box)):
            value = float(v.detach())
            running[k] = running.get(k, value) * 0.9 + 0.1 * value
        if step % 25 == 0:
            emit({"kind": "step", "step": step, "lr": lr_at(step - 1), **running})
        out_of_time = bool(budget_s) and progress(step) >= 1.0
        if step % args.eval_every == 0 or step == args.steps or out_of_time:
            emit({"kind": "val", "step": step, **validate(ema.module, val, args.scale, 0.5)})
            checkpoint(step)
            plot_curves(log_path, args.out / "curves.png")
        if out_of_time:
            emit({"kind": "stopped", "step": step, "reason": "minutes"})
            break
    emit({"kind": "end", "step": step})
    log.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
