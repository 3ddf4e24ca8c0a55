"""The learned apple detector: a small anchor-free network (harvestd/training) run by ONNX Runtime.

An image of any size is scaled by ``input_scale`` (model pixels per image pixel, the scale the
network was trained at: apples must look as large as in training), padded right and below to a
multiple of 32 and run whole (a 640x640 tile at 0.75 is 480x480; a 1280x720 frame is 960x544).
The network returns a centre heatmap and a box per stride-4 position; detections are the
heatmap's local maxima above ``score_threshold``, then non-maximum suppression at ``nms_iou``.
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from PIL import Image

from harvestd.perception.detection import Detection, Detector

F32 = npt.NDArray[np.float32]
U8 = npt.NDArray[np.uint8]

PAD_MULTIPLE = 32
PAD_VALUE = 114
MODEL_FILE = "apple_detector.onnx"


def shipped_model() -> Path:
    """The model file inside the package."""
    return Path(str(resources.files("harvestd.perception.models").joinpath(MODEL_FILE)))


def prepare(rgb: U8, input_scale: float) -> tuple[F32, float, float]:
    """The network's input (1, 3, H, W) float32 in 0..255 and the x and y scales applied."""
    h, w = rgb.shape[:2]
    nw, nh = max(1, round(w * input_scale)), max(1, round(h * input_scale))
    if (nw, nh) != (w, h):
        rgb = np.asarray(Image.fromarray(rgb).resize((nw, nh), Image.Resampling.BILINEAR))
    ph = -(-nh // PAD_MULTIPLE) * PAD_MULTIPLE
    pw = -(-nw // PAD_MULTIPLE) * PAD_MULTIPLE
    out = np.full((1, 3, ph, pw), PAD_VALUE, dtype=np.float32)
    out[0, :, :nh, :nw] = rgb.transpose(2, 0, 1)
    return out, nw / w, nh / h


def nms(boxes: F32, scores: F32, iou_threshold: float, contained: float | None = None) -> list[int]:
    """Indices kept by greedy non-maximum suppression, best score first: a box overlapping a
    better one by ``iou_threshold`` (intersection over union), or by ``contained`` of the
    smaller box's area (one inside the other; None: no such rule), is dropped. The second
    catches the fragment of an apple a branch or a stem crosses: a small box inside the whole
    apple's, whose union with it is large."""
    order = np.argsort(-scores, kind="stable")
    x0, y0, x1, y1 = boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3]
    areas = np.maximum(x1 - x0, 0) * np.maximum(y1 - y0, 0)
    keep: list[int] = []
    while order.size:
        i = int(order[0])
        keep.append(i)
        rest = order[1:]
        iw = np.maximum(0.0, np.minimum(x1[i], x1[rest]) - np.maximum(x0[i], x0[rest]))
        ih = np.maximum(0.0, np.minimum(y1[i], y1[rest]) - np.maximum(y0[i], y0[rest]))
        inter = iw * ih
        union = areas[i] + areas[rest] - inter
        overlap = np.where(union > 0, inter / np.maximum(union, 1e-9), 0.0)
        kept = overlap < iou_threshold
        if contained is not None:
            smaller = np.minimum(areas[i], areas[rest])
            kept &= np.where(smaller > 0, inter / np.maximum(smaller, 1e-9), 0.0) < contained
        order = rest[kept]
    return keep


def decode(
    heat: F32,
    boxes: F32,
    score_threshold: float,
    nms_iou: float,
    max_detections: int = 300,
    nms_contained: float | None = None,
) -> tuple[F32, F32]:
    """Boxes (k, 4) in network-input pixels and their scores (k,), best first, from the
    network's heatmap (1, 1, h, w) and boxes (1, 4, h, w)."""
    hm = heat[0, 0]
    padded = np.pad(hm, 1, mode="constant", constant_values=-1.0)
    h, w = hm.shape
    # A peak is no smaller than its eight neighbours.
    neighbours = np.max(
        np.stack([padded[dy : dy + h, dx : dx + w] for dy in range(3) for dx in range(3)]), axis=0
    )
    peaks = (hm >= neighbours) & (hm >= score_threshold)
    ys, xs = np.nonzero(peaks)
    scores = hm[ys, xs].astype(np.float32)
    if scores.size > max_detections:
        top = np.argsort(-scores, kind="stable")[:max_detections]
        ys, xs, scores = ys[top], xs[top], scores[top]
    found = boxes[0][:, ys, xs].T.astype(np.float32)
    if found.size == 0:
        return np.zeros((0, 4), dtype=np.float32), scores
    keep = nms(found, scores, nms_iou, nms_contained)
    return found[keep], scores[keep]


def to_detections(boxes: F32, scores: F32, sx: float, sy: float, w: int, h: int) -> list[Detection]:
    """Network-input boxes as image-pixel detections (clipped, at least 1 px a side)."""
    out = []
    for (x0, y0, x1, y1), score in zip(boxes.tolist(), scores.tolist(), strict=True):
        a0 = min(max(round(x0 / sx), 0), w - 1)
        b0 = min(max(round(y0 / sy), 0), h - 1)
        a1 = min(max(round(x1 / sx), a0 + 1), w)
        b1 = min(max(round(y1 / sy), b0 + 1), h)
        out.append(Detection(a0, b0, a1, b1, float(score)))
    return out


class ModelError(Exception):
    """The model file is missing or unusable."""


def load_session(path: Path, threads: int) -> Any:
    """An ONNX Runtime session on the CPU, ``threads`` intra-op threads; ModelError if the file
    is missing, unreadable or not the detector (input ``image``, outputs ``heat`` and
    ``boxes``)."""
    # ONNX Runtime (1.2x on) keeps a usage-telemetry store in ~/.cache unless told not to: the
    # robot writes nothing there and sends nothing. Read when the first session is made.
    os.environ.setdefault("ORT_DISABLE_TELEMETRY", "1")
    import onnxruntime as ort

    if not path.is_file():
        raise ModelError(f"model file {path} does not exist")
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # No busy-waiting between runs: ONNX Runtime's threads spin by default after each frame,
    # taking the cores the control loop (and, in tests, the emulated boards) need.
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    options.add_session_config_entry("session.inter_op.allow_spinning", "0")
    options.log_severity_level = 3
    try:
        session = ort.InferenceSession(
            str(path), sess_options=options, providers=["CPUExecutionProvider"]
        )
    except Exception as exc:  # onnxruntime raises its own (non-exported) exception types
        raise ModelError(f"model file {path} cannot be loaded: {exc}") from exc
    inputs = [i.name for i in session.get_inputs()]
    outputs = [o.name for o in session.get_outputs()]
    if inputs != ["image"] or outputs != ["heat", "boxes"]:
        raise ModelError(
            f"model file {path} is not the apple detector (inputs {inputs}, outputs {outputs}; "
            "expected ['image'] -> ['heat', 'boxes'])"
        )
    return session


class LearnedDetector(Detector):
    """Apples found by the trained network (boxes, no mask)."""

    def __init__(
        self,
        path: Path,
        input_scale: float,
        score_threshold: float,
        nms_iou: float,
        threads: int = 2,
        nms_contained: float | None = None,
    ) -> None:
        self.path = path
        self.input_scale = input_scale
        self.score_threshold = score_threshold
        self.nms_iou = nms_iou
        self.nms_contained = nms_contained
        self._session = load_session(path, threads)

    def raw(self, image: F32) -> tuple[F32, F32]:
        """The network's heatmap and boxes for a prepared input."""
        heat, boxes = self._session.run(["heat", "boxes"], {"image": image})
        return np.asarray(heat, dtype=np.float32), np.asarray(boxes, dtype=np.float32)

    def scored(self, rgb: U8, score_threshold: float) -> list[Detection]:
        """Detections down to ``score_threshold`` (benchmarks sweep it for a PR curve)."""
        image, sx, sy = prepare(rgb, self.input_scale)
        heat, boxes = self.raw(image)
        found, scores = decode(
            heat, boxes, score_threshold, self.nms_iou, nms_contained=self.nms_contained
        )
        return to_detections(found, scores, sx, sy, rgb.shape[1], rgb.shape[0])

    def detect(self, rgb: npt.NDArray[np.uint8]) -> list[Detection]:
        return self.scored(rgb, self.score_threshold)
