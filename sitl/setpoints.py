"""The SITL's offboard setpoints: SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED and
SET_ACTUATOR_CONTROL_TARGET, decoded (type masks, frames) into vehicle setpoints."""
from __future__ import annotations

import math

import numpy as np

from twdrone_mav.model import frames

from .mav2 import AUTOPILOT_COMPONENT, mavlink
from .position import Target
from .vehicle_io import AttitudeSetpoint


_ATT_IGNORE_RATES = 0b111
_ATT_IGNORE_THRUST = mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
_ATT_IGNORE_ATTITUDE = mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
_POS_FRAMES = (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_NED)


class SetpointService:
    """SitlServer's setpoint handlers (a mixin: `_HANDLERS` in server.py names them)."""

    def _on_attitude_target(self, msg):
        if not self._for_me(msg):
            return
        if self.vehicle.ap is not None:   # ArduCopter's reading (sitl/ardupilot.py)
            self._ap_attitude_target(msg)
            return
        v = self.vehicle
        prev = v.setpoint if isinstance(v.setpoint, AttitudeSetpoint) else None
        mask = msg.type_mask
        q = None if mask & _ATT_IGNORE_ATTITUDE else [float(c) for c in msg.q]
        thrust = None if mask & _ATT_IGNORE_THRUST else float(msg.thrust)
        rates_frd = None
        if mask & _ATT_IGNORE_RATES != _ATT_IGNORE_RATES:   # PX4: an ignored axis is a zero rate
            rates_frd = [0.0 if mask & (1 << i) else float(r)
                         for i, r in enumerate((msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate))]
        if (not _finite(q or []) or (thrust is not None and not math.isfinite(thrust))
                or not _finite(rates_frd or [])):
            self.counters["nan"] += 1
            return
        try:
            eta_d = (frames.attitude_ned_quaternion_to_nwu(q) if q is not None
                     else prev.eta_d if prev is not None else _level(v.plant.x[3]))
        except ValueError:  # a zero quaternion
            self.counters["invalid"] += 1
            return
        f = (frames.normalized_to_thrust(thrust, v.plant.thrust_max) if thrust is not None
             else prev.thrust if prev is not None else 0.0)
        rates = None if rates_frd is None else frames.body_rates_frd_to_flu(rates_frd)
        v.set_attitude_target(eta_d, f, self.clock(), rates=rates, attitude=q is not None)
        self._lockstep_advance(self.attitude_steps)

    def _on_position_target(self, msg):
        if not self._for_me(msg):
            return
        if msg.coordinate_frame not in _POS_FRAMES or msg.type_mask & mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET:
            self.counters["unsupported_frame"] += 1
            return
        mask = msg.type_mask

        def axes(first_bit, values):
            return np.array([math.nan if mask & (1 << (first_bit + i)) else float(v)
                             for i, v in enumerate(values)])

        pos = axes(0, (msg.x, msg.y, msg.z))
        vel = axes(3, (msg.vx, msg.vy, msg.vz))
        acc = axes(6, (msg.afx, msg.afy, msg.afz))
        yaw = math.nan if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE else float(msg.yaw)
        yaw_rate = math.nan if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else float(msg.yaw_rate)
        fields = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz)
        used = [v for i, v in enumerate(fields) if not mask & (1 << i)]
        used += [] if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE else [msg.yaw]
        used += [] if mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE else [msg.yaw_rate]
        if not _finite(used):
            self.counters["nan"] += 1
            return
        if not any(math.isfinite(x) for x in (*pos, *vel, *acc)):
            self.counters["invalid"] += 1
            return
        v = self.vehicle
        if msg.coordinate_frame == mavlink.MAV_FRAME_BODY_NED:   # PX4: rotated by the vehicle's yaw
            if np.isfinite(pos).any():
                self.counters["unsupported_frame"] += 1         # body-frame positions: not here
                return
            yaw_ned = -float(v.plant.x[3])
            c, s = math.cos(yaw_ned), math.sin(yaw_ned)
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            vel, acc = rot @ vel, rot @ acc
        target = Target(frames.vec_ned_to_nwu(pos), frames.vec_ned_to_nwu(vel), frames.vec_ned_to_nwu(acc),
                        yaw=-yaw if math.isfinite(yaw) else math.nan)
        if v.ap is not None and not v.ap.takes_position(v):   # ArduCopter: GUIDED only
            self.counters["ignored"] += 1
            self._lockstep_advance(self.attitude_steps)
            return
        v.set_position_target(target, self.clock(), yaw_rate=-yaw_rate if math.isfinite(yaw_rate) else math.nan)
        if v.ap is not None:
            v.ap.guided_setpoint(v)
        self._lockstep_advance(self.attitude_steps)

    def _on_actuator_target(self, msg):
        if msg.target_system not in (0, self.system_id) or msg.target_component not in (0, AUTOPILOT_COMPONENT):
            self.counters["wrong_target"] += 1
            return
        if msg.group_mlx != 0:
            self.counters["ignored"] += 1
            return
        c = [float(x) for x in msg.controls[:4]]
        if not _finite(c):
            self.counters["nan"] += 1
            return
        v = self.vehicle
        tau_frd = [min(max(x, -1.0), 1.0) * m for x, m in zip(c[:3], v.plant.torque_max)]
        v.set_torque_target(frames.vec_ned_to_nwu(tau_frd),
                            frames.normalized_to_thrust(c[3], v.plant.thrust_max), self.clock())
        self._lockstep_advance(self.torque_steps)


def _finite(values) -> bool:
    return all(math.isfinite(x) for x in values)


def _level(yaw):
    return [yaw, 0.0, 0.0]
