"""Localisation against the simulated camera's truth: the three methods (``surface``, the default,
with its silhouette fit; ``centroid``, the visible pixels' centroid; ``paper``) on rendered tree
sections, with the error across the line of sight (lateral, what the tube's 2 cm capture
tolerates least) and in 3-D, split into partly hidden (truth visible fraction < 0.9) and clear
apples, and the time per frame.

Scenes: the default render and a leafy one (five leaves hung around each apple, not two), seeds
from ``--seed`` on; the seeds of tests/perception are 11-14 and 21-24, so the default start (200)
is a set the method was not tuned on. Each detection is scored against the apple holding most of
its pixels (the colour detector's masks) or the apple its box overlaps most (the learned
detector's boxes, which localise through the box's inscribed ellipse).

    .venv/bin/python bench/localize_sim.py [--scenes 30] [--seed 200] [--detector colour|learned]

Writes bench/results/localize_sim.json (localize_sim_DETECTOR.json with --detector).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import save, table

from harvestd.config import HarvestdConfig
from harvestd.config.camera import CameraConfig
from harvestd.drivers.sim.render import Renderer
from harvestd.drivers.sim.scene import generate_scene
from harvestd.perception.evaluate import box_owner, mask_owner
from harvestd.perception.geometry import intrinsics_from_config
from harvestd.perception.localize import Method, localize, localize_surface
from harvestd.perception.pipeline import make_detector

METHODS: tuple[Method, ...] = ("surface", "centroid", "paper")
CAPTURE_MM = 20.0


def stats(values: list[float]) -> dict[str, float]:
    a = np.asarray(values)
    if a.size == 0:
        nan = float("nan")
        return {"n": 0, "median": nan, "p90": nan, "max": nan, "over_20mm": 0}
    return {
        "n": int(a.size),
        "median": float(np.median(a)),
        "p90": float(np.percentile(a, 90)),
        "max": float(a.max()),
        "over_20mm": int(np.count_nonzero(a > CAPTURE_MM)),
    }


def run(
    config: HarvestdConfig, cameras: dict[str, CameraConfig], seeds: list[int]
) -> dict[str, Any]:
    k = intrinsics_from_config(config.camera.intrinsics)
    perception = config.perception
    detector = make_detector(perception)
    errors: dict[str, list[float]] = {
        f"{m}/{kind}/{part}": []
        for m in METHODS
        for kind in ("lateral", "3d")
        for part in ("hidden", "clear")
    }
    sources: Counter[str] = Counter()
    detect_ms: list[float] = []
    method_ms: dict[str, list[float]] = {m: [] for m in METHODS}
    for camera in cameras.values():
        for seed in seeds:
            scene = generate_scene(config.sim.scene, np.random.default_rng(seed))
            shot = Renderer(camera, np.random.default_rng(seed)).render(scene)
            start = time.perf_counter()
            found = detector.detect(shot.rgb)
            detect_ms.append(1000.0 * (time.perf_counter() - start))
            masks = [(t.mask_origin, t.mask) for t in shot.truth]
            boxes = [t.bbox for t in shot.truth]
            # A detection with a mask (colour) belongs to the apple under most of its pixels;
            # a box alone (learned) to the apple whose box it overlaps most (IoU >= 0.5).
            owners = [
                mask_owner(d, masks) if d.mask is not None else box_owner(d, boxes) for d in found
            ]
            for method in METHODS:
                start = time.perf_counter()
                points = [
                    localize(
                        shot.depth_m, k, d, method, perception.apple_radius_m, perception.silhouette
                    )
                    for d in found
                ]
                method_ms[method].append(1000.0 * (time.perf_counter() - start))
                for point, owner in zip(points, owners, strict=True):
                    if owner is None or point is None:
                        continue
                    truth = shot.truth[owner]
                    part = "hidden" if truth.visible_fraction < 0.9 else "clear"
                    centre = truth.centre_cam_m
                    ray = centre / np.linalg.norm(centre)
                    e = point - centre
                    lateral = 1000.0 * float(np.linalg.norm(e - (e @ ray) * ray))
                    errors[f"{method}/lateral/{part}"].append(lateral)
                    errors[f"{method}/3d/{part}"].append(1000.0 * float(np.linalg.norm(e)))
            for d, owner in zip(found, owners, strict=True):
                if owner is not None:
                    fix = localize_surface(
                        shot.depth_m, k, d, perception.apple_radius_m, perception.silhouette
                    )
                    if fix is not None:
                        sources[fix.source] += 1
    return {
        "errors_mm": {key: stats(v) for key, v in errors.items()},
        "errors_mm_all": {
            f"{m}/{kind}": stats(errors[f"{m}/{kind}/hidden"] + errors[f"{m}/{kind}/clear"])
            for m in METHODS
            for kind in ("lateral", "3d")
        },
        "surface_sources": dict(sources),
        "ms_per_frame": {
            "detect": float(np.median(detect_ms)),
            **{f"localize_{m}": float(np.median(v)) for m, v in method_ms.items()},
        },
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=30, help="seeds per render setting")
    parser.add_argument("--seed", type=int, default=200, help="first seed")
    parser.add_argument(
        "--detector", choices=("colour", "learned"), help="default: the built-in default's"
    )
    args = parser.parse_args()
    config = HarvestdConfig()
    if args.detector:
        perception = config.perception.model_copy(update={"detector": args.detector})
        config = config.model_copy(update={"perception": perception})
    leafy = config.camera.render.model_copy(update={"leaves_per_apple": 5})
    cameras = {
        "default": config.camera,
        "leafy": config.camera.model_copy(update={"render": leafy}),
    }
    seeds = list(range(args.seed, args.seed + args.scenes))
    result = run(config, cameras, seeds)
    rows = []
    for part in ("hidden", "clear"):
        for method in METHODS:
            lat = result["errors_mm"][f"{method}/lateral/{part}"]
            e3 = result["errors_mm"][f"{method}/3d/{part}"]
            rows.append(
                [
                    part,
                    method,
                    lat["n"],
                    f"{lat['median']:.1f}",
                    f"{lat['p90']:.1f}",
                    f"{lat['max']:.1f}",
                    f"{e3['median']:.1f}",
                    f"{e3['p90']:.1f}",
                    f"{e3['max']:.1f}",
                    e3["over_20mm"],
                ]
            )
    print(
        table(
            [
                "apples",
                "method",
                "n",
                "lat med",
                "lat p90",
                "lat max",
                "3d med",
                "3d p90",
                "3d max",
                "3d > 20",
            ],
            rows,
        )
    )
    ms = result["ms_per_frame"]
    print(
        f"per frame (median): detect {ms['detect']:.1f} ms; localise all detections: "
        + ", ".join(f"{m} {ms['localize_' + m]:.1f} ms" for m in METHODS)
    )
    print(f"surface centres from: {result['surface_sources']}")
    payload = {
        "scenes_per_setting": args.scenes,
        "first_seed": args.seed,
        "detector": config.perception.detector,
        **result,
    }
    name = "localize_sim" if args.detector is None else f"localize_sim_{args.detector}"
    print(f"wrote {save(name, payload)}")


if __name__ == "__main__":
    main()
