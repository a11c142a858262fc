"""The SITL's depth camera served (issue 32): each frame, when due, as one UDP datagram to
[sitl.depth_camera] address:port (model/depth_wire.py), where the companion's depth source
listens (twdrone_mav/link/depth_source.py) - a camera's stream beside the autopilot's MAVLink,
as a real camera on the companion computer is.

Sent with the range ring's frame, before the telemetry set (sitl/telemetry.py _send_sensors):
in lockstep the companion, which plans only once the set is in, finds the frame already in its
socket. The socket never blocks the SITL: a send that fails (nobody listening, a full buffer) is
counted (truth counters depth_frames_sent, depth_send_errors), never raised.
"""
from __future__ import annotations

import socket

from twdrone_mav.model.depth_wire import encode


class DepthSender:
    def __init__(self, cfg, counters):
        from .sensors import DepthCamera   # numba's kernels: only with a camera (as the ring's)
        c = cfg.sitl.depth_camera
        self.camera = DepthCamera(c, cfg.vehicle, cfg.sitl.seed)
        self.to = (c.address, c.port)
        self.counters = counters
        self.seq = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)

    def send_due(self, plant) -> None:
        """The camera's frame of the true body in the true world, when one is due at plant.t."""
        if not self.camera.due(plant.t):
            return
        data = encode(self.camera.frame(plant.x, plant.world_rows, plant.t), self.seq)
        self.seq += 1
        try:
            self.sock.sendto(data, self.to)
            self.counters["depth_frames_sent"] += 1
        except OSError:
            self.counters["depth_send_errors"] += 1

    def close(self) -> None:
        self.sock.close()


def depth_sender(cfg, counters) -> DepthSender | None:
    """[sitl.depth_camera] enabled with a port: its sender; else None."""
    c = cfg.sitl.depth_camera
    return DepthSender(cfg, counters) if c.enabled and c.port else None
