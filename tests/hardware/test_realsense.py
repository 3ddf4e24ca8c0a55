"""The RealSense backend on an ``rs.software_device``: real framesets through the real pipeline,
aligned to colour, deprojected with the colour intrinsics; only the newest frame is kept."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from harvestd.config import parse_config
from harvestd.drivers.realsense import RealSenseCamera, _ClockMap, sdk_error
from harvestd.errors import CameraUnavailable, DeviceTimeout
from harvestd.perception.geometry import deproject
from tests.hardware import realsense_rig as rig

# The SDK delivers framesets on threads of its own, in wall time.
pytestmark = pytest.mark.wallclock


def _config(timeout_s: float = 0.3) -> object:
    return parse_config(
        f"camera:\n  kind: realsense\n  fps: {rig.FPS}\n  capture_timeout_s: {timeout_s}\n"
        f"  intrinsics: {{width_px: {rig.W}, height_px: {rig.H}}}\n",
        "<test>",
    )


async def _wait_received(camera: RealSenseCamera, count: int) -> None:
    for _ in range(1000):  # 5 s of the wall clock, at most
        if camera.frames_received >= count:
            return
        await asyncio.sleep(0.005)
    raise AssertionError(f"the SDK delivered {camera.frames_received} framesets, not {count}")


async def test_frames_are_aligned_to_colour_and_deproject_correctly() -> None:
    soft = rig.software_camera()
    camera = RealSenseCamera(_config(), device=soft.device)  # type: ignore[arg-type]
    async with camera:
        soft.push(1, 1000.0)
        frame = await camera.capture()
    assert frame.intrinsics == rig.COLOUR  # the colour stream's, from the device
    assert frame.rgb.shape == (rig.H, rig.W, 3)
    assert frame.rgb.dtype == np.uint8
    assert frame.depth_m.shape == (rig.H, rig.W)
    assert frame.depth_m.dtype == np.float32
    assert rig.frame_number_of(frame.rgb) == 1
    assert camera.depth_scale_m == pytest.approx(rig.DEPTH_UNITS_M)

    # The board, seen in the aligned depth: its size in pixels is the colour camera's (the
    # depth camera's longer focal length would show it 21 px wide, not 18), and its centre,
    # deprojected with the frame's intrinsics, is the board's centre in the colour camera's
    # frame (the depth frame's, moved by the extrinsic), within the SDK's one-pixel raster.
    board = (frame.depth_m > 0.0) & (frame.depth_m < 1.0)
    rows, cols = np.nonzero(board)
    centre = np.add(rig.BOARD_CENTRE_DEPTH_M, rig.DEPTH_TO_COLOUR_M)
    z = float(np.median(frame.depth_m[board]))
    assert z == pytest.approx(centre[2], abs=0.002)
    colour = frame.intrinsics
    width_px = 2 * rig.BOARD_HALF_M / z * colour.fx_px
    height_px = 2 * rig.BOARD_HALF_M / z * colour.fy_px
    assert cols.max() - cols.min() + 1 == pytest.approx(width_px, abs=1.0)
    assert rows.max() - rows.min() + 1 == pytest.approx(height_px, abs=1.0)
    u = (cols.min() + cols.max()) / 2.0
    v = (rows.min() + rows.max()) / 2.0
    point = deproject(u, v, z, colour)
    pixel_x, pixel_y = z / colour.fx_px, z / colour.fy_px
    assert abs(point[0] - centre[0]) <= pixel_x
    assert abs(point[1] - centre[1]) <= pixel_y
    # Not the depth camera's view: the 30 mm between the imagers shows (4.5 px).
    assert abs(point[0] - rig.BOARD_CENTRE_DEPTH_M[0]) > 3 * pixel_x
    wall = frame.depth_m[~board & (frame.depth_m > 0.0)]
    assert float(np.median(wall)) == pytest.approx(rig.WALL_M, abs=0.002)
    # Colour pixels no depth pixel maps to (outside the depth camera's narrower view, and
    # the board's shadow) are 0, "no depth".
    assert (frame.depth_m == 0.0).any()


async def test_only_the_newest_frame_is_kept_and_stamps_follow_the_hardware_clock() -> None:
    soft = rig.software_camera()
    camera = RealSenseCamera(_config(timeout_s=0.2), device=soft.device)  # type: ignore[arg-type]
    async with camera:
        for n in range(1, 9):
            soft.push(n, 5000.0 + n * 1000.0 / rig.FPS)
            await asyncio.sleep(0.002)
        await _wait_received(camera, 8)
        first = await camera.capture()
        assert rig.frame_number_of(first.rgb) == 8  # the older seven were overwritten
        assert camera.last_info is not None
        assert camera.last_info.domain.endswith("hardware_clock")
        # Nothing new: the same frame is not handed out twice.
        with pytest.raises(DeviceTimeout, match="no new frame"):
            await camera.capture()
        # Frame 9 was taken one period after frame 8 but reaches the host 200 ms late.
        soft.push(9, 5000.0 + 9 * 1000.0 / rig.FPS)
        second = await camera.capture()
        now = asyncio.get_running_loop().time()
    assert rig.frame_number_of(second.rgb) == 9
    # Stamps are on the loop clock, in the past, and spaced by the camera's own clock: the
    # late delivery does not move frame 9's stamp.
    assert second.stamp_s <= now
    assert now - second.stamp_s > 0.15
    assert second.stamp_s - first.stamp_s == pytest.approx(1.0 / rig.FPS, abs=0.002)


async def test_capture_times_out_when_the_camera_sends_nothing() -> None:
    soft = rig.software_camera()
    camera = RealSenseCamera(_config(timeout_s=0.1), device=soft.device)  # type: ignore[arg-type]
    async with camera:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        with pytest.raises(DeviceTimeout):
            await camera.capture()
        assert loop.time() - t0 == pytest.approx(0.1, abs=0.08)


async def test_no_camera_connected_is_a_clear_error() -> None:
    camera = RealSenseCamera(_config())  # type: ignore[arg-type]
    with pytest.raises(CameraUnavailable, match="no RealSense camera") as caught:
        await camera.open()
    assert caught.value.cause == "no-camera"
    await camera.close()  # nothing was opened: still fine


def test_a_missing_libusb_or_sdk_is_named() -> None:
    libusb = sdk_error(ImportError("libusb-1.0.so.0: cannot open shared object file"))
    assert libusb.cause == "no-libusb"
    assert "apt-get install libusb-1.0-0" in str(libusb)
    sdk = sdk_error(ModuleNotFoundError("No module named 'pyrealsense2'"))
    assert sdk.cause == "no-sdk"
    assert "harvestd[realsense]" in str(sdk)


def test_clock_map_keeps_the_least_delayed_offset() -> None:
    clock = _ClockMap(drift=0.0)
    assert clock.stamp(1.000, 11.020) == pytest.approx(11.020)  # first: offset 10.020
    assert clock.stamp(1.100, 11.105) == pytest.approx(11.105)  # less delay: offset 10.005
    assert clock.stamp(1.200, 11.290) == pytest.approx(11.205)  # a late arrival: no jitter
