"""An ``rs.software_device`` that looks like a small D435i: a depth and a colour sensor with
different intrinsics, a known depth-to-colour extrinsic, and framesets built from arrays.

The scene is a wall at ``WALL_M`` with a square board, facing the camera, centred at
``BOARD_CENTRE_DEPTH_M`` in the depth camera's frame (optical: x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import pyrealsense2 as rs

from harvestd.drivers.interfaces import Intrinsics

W, H, FPS = 160, 120, 30
DEPTH_UNITS_M = 0.001
DEPTH = Intrinsics(W, H, fx_px=140.0, fy_px=140.0, cx_px=79.5, cy_px=59.5)
COLOUR = Intrinsics(W, H, fx_px=120.0, fy_px=122.0, cx_px=80.25, cy_px=60.25)
DEPTH_TO_COLOUR_M = (0.03, 0.0, 0.0)  # the colour imager 30 mm along the depth x axis
WALL_M = 1.5
BOARD_CENTRE_DEPTH_M = (0.05, -0.03, 0.8)
BOARD_HALF_M = 0.06


def _rs_intrinsics(i: Intrinsics) -> Any:
    out = rs.intrinsics()
    out.width, out.height = i.width_px, i.height_px
    out.fx, out.fy, out.ppx, out.ppy = i.fx_px, i.fy_px, i.cx_px, i.cy_px
    out.model = rs.distortion.none
    out.coeffs = [0.0] * 5
    return out


def depth_image() -> npt.NDArray[np.uint16]:
    """The wall with the board in front of it, z16 in ``DEPTH_UNITS_M``."""
    cx, cy, z = BOARD_CENTRE_DEPTH_M
    u = np.arange(W, dtype=np.float64)
    v = np.arange(H, dtype=np.float64)
    x = (u - DEPTH.cx_px) / DEPTH.fx_px * z  # where each ray meets the board's plane
    y = (v - DEPTH.cy_px) / DEPTH.fy_px * z
    on_board = (np.abs(y - cy)[:, None] < BOARD_HALF_M) & (np.abs(x - cx)[None, :] < BOARD_HALF_M)
    depth = np.where(on_board, z, WALL_M) / DEPTH_UNITS_M
    return np.round(depth).astype(np.uint16)


def colour_image(number: int) -> npt.NDArray[np.uint8]:
    """Flat colour that encodes the frame number (R = low byte, G = high byte)."""
    image = np.zeros((H, W, 3), dtype=np.uint8)
    image[..., 0] = number & 0xFF
    image[..., 1] = (number >> 8) & 0xFF
    image[..., 2] = 200
    return image


def frame_number_of(rgb: npt.NDArray[np.uint8]) -> int:
    return int(rgb[0, 0, 0]) | int(rgb[0, 0, 1]) << 8


@dataclass
class SoftwareCamera:
    """The device and what feeding it needs (all kept alive together)."""

    device: Any
    depth_sensor: Any
    colour_sensor: Any
    depth_profile: Any
    colour_profile: Any

    def push(self, number: int, device_ms: float) -> None:
        """One depth and one colour frame with this number and hardware timestamp."""
        for sensor, profile, pixels, bpp in (
            (self.depth_sensor, self.depth_profile, depth_image(), 2),
            (self.colour_sensor, self.colour_profile, colour_image(number), 3),
        ):
            frame = rs.software_video_frame()
            frame.pixels = pixels
            frame.stride = W * bpp
            frame.bpp = bpp
            frame.timestamp = device_ms
            frame.domain = rs.timestamp_domain.hardware_clock
            frame.frame_number = number
            frame.profile = profile.as_video_stream_profile()
            if bpp == 2:
                frame.depth_units = DEPTH_UNITS_M
            sensor.on_video_frame(frame)


def software_camera() -> SoftwareCamera:
    device = rs.software_device()
    depth_sensor = device.add_sensor("Stereo Module")
    colour_sensor = device.add_sensor("RGB Camera")

    def stream(kind: Any, uid: int, fmt: Any, bpp: int, intrinsics: Intrinsics) -> Any:
        s = rs.video_stream()
        s.type, s.index, s.uid = kind, 0, uid
        s.width, s.height, s.fps, s.bpp, s.fmt = W, H, FPS, bpp, fmt
        s.intrinsics = _rs_intrinsics(intrinsics)
        return s

    depth_profile = depth_sensor.add_video_stream(
        stream(rs.stream.depth, 0, rs.format.z16, 2, DEPTH), True
    )
    colour_profile = colour_sensor.add_video_stream(
        stream(rs.stream.color, 1, rs.format.rgb8, 3, COLOUR), True
    )
    depth_sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS_M)
    extrinsics = rs.extrinsics()
    extrinsics.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    extrinsics.translation = list(DEPTH_TO_COLOUR_M)
    depth_profile.register_extrinsics_to(colour_profile, extrinsics)
    device.create_matcher(rs.matchers.default)
    device.register_info(rs.camera_info.name, "software D435i")
    device.register_info(rs.camera_info.serial_number, "0000")
    return SoftwareCamera(device, depth_sensor, colour_sensor, depth_profile, colour_profile)
