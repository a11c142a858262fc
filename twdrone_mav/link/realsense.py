"""An Intel RealSense depth camera on the companion computer (sensing.depth.source = "realsense",
the `realsense` extra: pyrealsense2, imported only here and only then).

The camera gives z-depth (along its optical axis) on a pinhole image; the map takes ranges along
the rays of a model.depth_camera.DepthFrame (evenly spaced in angle, [sensing.depth] width x
height over the camera's own field of view). `ranges_from_zdepth` resamples one into the other
(the nearest pixel on each ray: a thin thing between two rays is missed, as it is by the SITL's
camera at the same resolution). Its mount and tilt on the body are [sensing.depth]'s, the frames
are stamped with the vehicle's time of their capture (the link's clock), and distortion is
ignored (a D4xx's depth stream has none).
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..errors import ConfigError, LinkError
from ..model.depth_camera import DepthFrame, pixel_rays
from ..model.frames import camera_flu_to_optical
from .depth_source import POLL_S, DepthSource

STREAM = (848, 480, 15)   # the camera's depth stream: pixels, frames per second (a D435's native)
INSTALL_HINT = "pip install 'twdrone-mav[realsense]'"


def ranges_from_zdepth(z, fx, fy, ppx, ppy, width, height, hfov, vfov, min_range, max_range):
    """(height * width,) float32 ranges along a DepthFrame's untilted rays, row by row, from a
    z-depth image z (H, W) in m with pinhole intrinsics fx, fy, ppx, ppy (pixels; a pixel's index
    is its centre, as librealsense's). A ray off the image, on a 0 (no return) or outside
    [min_range, max_range]: 0."""
    z = np.asarray(z, dtype=np.float64)
    o = camera_flu_to_optical(pixel_rays(width, height, hfov, vfov, 0.0))
    ahead = o[:, 2] > 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.rint(ppx + fx * o[:, 0] / o[:, 2])
        v = np.rint(ppy + fy * o[:, 1] / o[:, 2])
    inside = ahead & (u >= 0) & (u < z.shape[1]) & (v >= 0) & (v < z.shape[0])
    r = np.zeros(len(o))
    zi = z[v[inside].astype(int), u[inside].astype(int)]
    r[inside] = zi / o[inside, 2]   # a unit ray: z-depth / cos(angle to the axis)
    r[~((r >= min_range) & (r <= max_range))] = 0.0
    return r.astype(np.float32)


def fov_of(size: int, f: float) -> float:
    """The field of view (rad) of `size` pixels at focal length f (pixels)."""
    return 2.0 * math.atan(0.5 * size / f)


class RealSenseDepth(DepthSource):
    """The first RealSense found; start() starts its pipeline's thread. ConfigError without
    pyrealsense2, LinkError without a camera."""

    describe = "the RealSense camera"

    def __init__(self, depth_cfg, clock=None):
        super().__init__()
        try:
            import pyrealsense2 as rs
        except ImportError:
            raise ConfigError('sensing.depth.source = "realsense" needs pyrealsense2, which is not '
                              f"installed: {INSTALL_HINT}") from None
        self.cfg, self.clock, self.rs = depth_cfg, clock, rs   # clock: Link.attach_depth's
        self.counts["depth_frames_unstamped"] = 0
        self.pipeline = rs.pipeline()
        config = rs.config()
        config.enable_stream(rs.stream.depth, STREAM[0], STREAM[1], rs.format.z16, STREAM[2])
        try:
            profile = self.pipeline.start(config)
        except RuntimeError as exc:   # librealsense's "No device connected" and the like
            raise LinkError(f"no RealSense depth camera to start ({exc}): is one plugged in, and "
                            "does `rs-enumerate-devices` list it?") from None
        self.scale = profile.get_device().first_depth_sensor().get_depth_scale()
        i = profile.get_stream(rs.stream.depth).as_video_stream_profile().get_intrinsics()
        self.intrinsics = (i.fx, i.fy, i.ppx, i.ppy)
        self.hfov, self.vfov = fov_of(i.width, i.fx), fov_of(i.height, i.fy)

    def _run(self):
        c = self.cfg
        while not self._stop.is_set():
            try:
                frames = self.pipeline.wait_for_frames(int(1e3 * POLL_S))
            except RuntimeError:   # no frame within the wait: look at _stop again
                continue
            depth = frames.get_depth_frame()
            now = time.monotonic()
            # a host-clock stamp (global or system time) says how old the frame is; the
            # camera's own clock does not: then its arrival
            hw = depth.get_frame_timestamp_domain() == self.rs.timestamp_domain.hardware_clock
            age = 0.0 if hw else max(0.0, time.time() - 1e-3 * depth.get_timestamp())
            clock = self.clock
            t_usec = clock(now - age) if clock is not None else None
            z = np.asanyarray(depth.get_data()) * self.scale
            ranges = ranges_from_zdepth(z, *self.intrinsics, c.width, c.height, self.hfov,
                                        self.vfov, c.min_range, c.max_range)
            with self.lock:
                if t_usec is None:   # no telemetry yet: no vehicle time to place it at
                    self.counts["depth_frames_unstamped"] += 1
                    continue
                self._put(DepthFrame(t_usec, c.width, c.height, self.hfov, self.vfov,
                                     math.radians(c.tilt_deg), tuple(c.mount), ranges,
                                     c.min_range, c.max_range))

    def close(self):
        super().close()
        try:
            self.pipeline.stop()
        except RuntimeError:   # never started, or already stopped
            pass
