"""Which labelled mask a detection lies on."""

from __future__ import annotations

import numpy as np
import pytest

from harvestd.perception.detection import Detection
from harvestd.perception.evaluate import mask_owner


def test_a_detection_belongs_to_the_mask_holding_most_of_its_pixels() -> None:
    blob = np.ones((10, 10), dtype=np.bool_)
    det = Detection(20, 30, 30, 40, 1.0, blob)
    left = ((15, 30), np.ones((10, 8), dtype=np.bool_))  # columns 15..22: 3 of its columns
    right = ((23, 28), np.ones((14, 10), dtype=np.bool_))  # columns 23..32: 7 of them
    far = ((100, 100), np.ones((5, 5), dtype=np.bool_))
    assert mask_owner(det, [left, right, far]) == 1
    assert mask_owner(det, [left, far]) is None  # 30 of its 100 pixels: not enough
    assert mask_owner(det, []) is None
    with pytest.raises(ValueError, match="mask"):
        mask_owner(Detection(0, 0, 5, 5, 1.0), [left])
