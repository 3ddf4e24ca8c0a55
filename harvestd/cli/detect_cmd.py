"""``harvestd detect IMAGE... [--config F] [--json]``: the configured detector on image files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from PIL import Image, UnidentifiedImageError

from harvestd.cli.common import EXIT_OK, EXIT_USAGE, add_config_option, config_from, print_json
from harvestd.perception.pipeline import make_detector


def register(sub: Any) -> None:
    p: argparse.ArgumentParser = sub.add_parser(
        "detect",
        help="find apples in image files",
        description="Run the configured apple detector on each IMAGE (any format Pillow "
        "reads) and print the boxes: pixels x0 y0 x1 y1 (exclusive ends) and a score 0..1, "
        'best first. With --json: [{"file": ..., "boxes": [[x0, y0, x1, y1, score], ...]}]. '
        "Exit 2 if a file is missing or is not an image.",
    )
    p.add_argument("images", nargs="+", metavar="IMAGE")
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


def _detect(args: argparse.Namespace) -> int:
    detector = make_detector(config_from(args).perception)
    images = []
    for name in args.images:
        if Path(name).is_dir():
            print(f"harvestd detect: {name}: is a directory", file=sys.stderr)
            return EXIT_USAGE
        try:
            images.append((name, read_rgb(name)))
        except OSError as exc:
            print(f"harvestd detect: {exc}", file=sys.stderr)
            return EXIT_USAGE
    results = []
    for name, rgb in images:
        boxes = [[d.x0, d.y0, d.x1, d.y1, d.score] for d in detector.detect(rgb)]
        results.append({"file": name, "boxes": boxes})
    if args.json:
        print_json(results)
        return EXIT_OK
    for result in results:
        boxes = result["boxes"]
        print(f"{result['file']}: {len(boxes)} apple{'s' if len(boxes) != 1 else ''}")
        for x0, y0, x1, y1, score in boxes:
            print(f"  {x0:5d} {y0:5d} {x1:5d} {y1:5d}  {score:.2f}")
    return EXIT_OK
