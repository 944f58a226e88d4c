"""Writes real RealSense recordings for the tests: frames are injected into the SDK's own ``software_device`` and
recorded by the SDK's ``recorder``; the camera backend then plays them back through the same ``pipeline`` a live camera uses.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hal.realsense.camera import import_pyrealsense2

SERIAL = "SW0001"


def ramp_depth(width: int, height: int, index: int) -> np.ndarray:
    """Depth in millimetre counts: a left-to-right ramp 0.5..0.9 m plus 1 mm per frame, with a hole and a far patch."""
    d = np.tile(np.linspace(500, 900, width), (height, 1)).astype(np.uint16) + np.uint16(index)
    d[:4, :4] = 0  # no return
    d[-4:, -4:] = 5000  # 5 m: beyond max_depth_m = 3 m
    return d


def write_recording(
    path: Path,
    *,
    n_frames: int = 30,
    width: int = 64,
    height: int = 48,
    period_s: float = 0.02,
    depth_units_m: float = 0.001,
    color: bool = True,
    color_model: str = "brown_conrady",
    color_coeffs: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0),
    depth_fn: Callable[[int, int, int], np.ndarray] = ramp_depth,
) -> Path:
    rs = import_pyrealsense2()
    sd = rs.software_device()
    sd.register_info(rs.camera_info.serial_number, SERIAL)
    sd.register_info(rs.camera_info.name, "Software D435")
    depth_sensor = sd.add_sensor("Stereo Module")
    di = rs.intrinsics()
    di.width, di.height, di.fx, di.fy, di.ppx, di.ppy = width, height, 0.9 * width, 0.9 * width, width / 2, height / 2
    di.model, di.coeffs = rs.distortion.brown_conrady, [0.0] * 5
    vs = rs.video_stream()
    vs.type, vs.index, vs.uid, vs.width, vs.height, vs.fps, vs.bpp, vs.fmt = (
        rs.stream.depth, 0, 0, width, height, 30, 2, rs.format.z16)
    vs.intrinsics = di
    dprof = depth_sensor.add_video_stream(vs).as_video_stream_profile()
    depth_sensor.add_read_only_option(rs.option.depth_units, depth_units_m)
    profiles = [dprof]
    sensors = [depth_sensor]
    if color:
        color_sensor = sd.add_sensor("RGB Camera")
        ci = rs.intrinsics()
        ci.width, ci.height, ci.fx, ci.fy, ci.ppx, ci.ppy = width, height, width, width, width / 2 - 0.5, height / 2 - 0.5
        ci.model, ci.coeffs = getattr(rs.distortion, color_model), list(color_coeffs)
        cvs = rs.video_stream()
        cvs.type, cvs.index, cvs.uid, cvs.width, cvs.height, cvs.fps, cvs.bpp, cvs.fmt = (
            rs.stream.color, 0, 1, width, height, 30, 3, rs.format.rgb8)
        cvs.intrinsics = ci
        cprof = color_sensor.add_video_stream(cvs).as_video_stream_profile()
        ext = rs.extrinsics()
        ext.rotation, ext.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
        dprof.register_extrinsics_to(cprof, ext)
        sd.create_matcher(rs.matchers.dlr_c)
        profiles.append(cprof)
        sensors.append(color_sensor)
    recorder = rs.recorder(str(path), sd)
    rec_sensors = recorder.query_sensors()
    for s, p in zip(rec_sensors, profiles, strict=True):
        s.open(p)
        s.start(lambda f: None)
    for n in range(n_frames):
        img = np.ascontiguousarray(depth_fn(width, height, n))
        f = rs.software_video_frame()
        f.pixels, f.bpp, f.stride, f.timestamp, f.frame_number, f.profile = img, 2, width * 2, n * 33.3, n, dprof
        f.domain = rs.timestamp_domain.hardware_clock
        depth_sensor.on_video_frame(f)
        if color:
            c = np.zeros((height, width, 3), np.uint8)
            c[..., 0] = n % 256
            c[..., 1] = 200
            g = rs.software_video_frame()
            g.pixels, g.bpp, g.stride, g.timestamp, g.frame_number, g.profile = c, 3, width * 3, n * 33.3, n, profiles[1]
            g.domain = rs.timestamp_domain.hardware_clock
            sensors[1].on_video_frame(g)
        time.sleep(period_s)
    for s in rec_sensors:
        s.stop()
        s.close()
    del recorder, rec_sensors
    return path
