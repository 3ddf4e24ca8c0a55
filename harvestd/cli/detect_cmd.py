"""``harvestd detect IMAGE... [--config F] [--json]``: the configured detector on image files."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from PIL import Image, UnidentifiedImageError

from harvestd.cli.common import EXIT_OK, add_config_option, config_from, fail, print_json
from harvestd.perception.overlay import draw_detections
from harvestd.perception.pipeline import make_detector


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "detect",
        help="find apples in image files",
        description="Run the configured apple detector on each IMAGE (any format Pillow "
        "reads) and print the boxes: pixels x0 y0 x1 y1 (exclusive ends) and a score 0..1, "
        'best first. With --json: [{"file": ..., "boxes": [[x0, y0, x1, y1, score], ...]}]. '
        "With --overlay DIR, also writes each image to DIR/NAME.png with its boxes and scores "
        "drawn. Exit 2 if a file is missing or is not an image, or DIR cannot be written.",
    )
    p.add_argument("images", nargs="+", metavar="IMAGE", help="image files (JPEG, PNG, ...)")
    p.add_argument(
        "--overlay",
        metavar="DIR",
        help="write each image with its boxes drawn to DIR/NAME.png (DIR is created)",
    )
    add_config_option(p)
    p.add_argument("--json", action="store_true", help="print one JSON array")
    p.set_defaults(func=_detect)


def read_rgb(path: str) -> npt.NDArray[np.uint8]:
    """The image at ``path`` as (H, W, 3) uint8; ``OSError`` naming the file if unreadable."""
    try:
        with Image.open(path) as image:
            rgb: npt.NDArray[np.uint8] = np.asarray(image.convert("RGB"), dtype=np.uint8)
    except FileNotFoundError:
        raise OSError(f"{path}: no such file") from None
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise OSError(f"{path}: not a readable image ({exc})") from None
    return rgb


def overlay_paths(directory: str, names: list[str]) -> list[Path]:
    """DIR/NAME.png for each image; a name seen before gets -2, -3, ... (two photo.jpg from two
    folders do not overwrite each other)."""
    out: list[Path] = []
    seen: set[str] = set()
    for name in names:
        stem = Path(name).stem
        candidate, n = stem, 1
        while candidate in seen:
            n += 1
            candidate = f"{stem}-{n}"
        seen.add(candidate)
        out.append(Path(directory) / f"{candidate}.png")
    return out


def _detect(args: argparse.Namespace) -> int:
    detector = make_detector(config_from(args).perception)
    images = []
    for name in args.images:
        if Path(name).is_dir():
            return fail("detect", f"{name}: is a directory")
        try:
            images.append((name, read_rgb(name)))
        except OSError as exc:
            return fail("detect", str(exc))
    results = []
    overlays = overlay_paths(args.overlay, [name for name, _ in images]) if args.overlay else []
    for i, (name, rgb) in enumerate(images):
        found = detector.detect(rgb)
        results.append({"file": name, "boxes": [[d.x0, d.y0, d.x1, d.y1, d.score] for d in found]})
        if overlays:
            try:
                overlays[i].parent.mkdir(parents=True, exist_ok=True)
                draw_detections(rgb, found).save(overlays[i])
            except OSError as exc:
                return fail("detect", f"{overlays[i]}: {exc.strerror or exc}")
    if args.json:
        print_json(results)
        return EXIT_OK
    for i, result in enumerate(results):
        boxes = result["boxes"]
        drawn = f" (drawn: {overlays[i]})" if overlays else ""
        print(f"{result['file']}: {len(boxes)} apple{'s' if len(boxes) != 1 else ''}{drawn}")
        for x0, y0, x1, y1, score in boxes:
            print(f"  {x0:5d} {y0:5d} {x1:5d} {y1:5d}  {score:.2f}")
    return EXIT_OK
