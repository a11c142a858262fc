"""What the SITL vehicle flies: the thrust and torque from the setpoint in force (attitude,
body rates, torque or position, through the paper's law or PX4's cascade) and collision events."""
from __future__ import annotations

import math

import numpy as np

from twdrone_mav.model import frames
from twdrone_mav.model.attitude import attitude_torque

from . import position
from .modes import Mode
from .vehicle_io import _ZERO3, AttitudeSetpoint, Event, TorqueSetpoint

LANDED_XY_SPEED = 0.005  # m/s: Land on the ground brakes until below this (model.settle: still), then idles
_BRAKE = position.Target(np.full(3, math.nan), np.array([0.0, 0.0, math.nan]))   # stop, stay down


class FlightControl:
    """Vehicle's controllers (a mixin: Vehicle holds the state it reads and writes)."""

    def command(self) -> tuple[float, np.ndarray]:
        """(thrust N, body torque FLU N m) for the next plant step."""
        self.flown = None   # (eta_d, eta_dot_d) of an attitude demand (the DataFlash log's target)
        if not self.armed or self.faults.killed:   # the RC kill switch: motors off
            return 0.0, _ZERO3
        demand = self._demand()
        if demand is None:
            return 0.0, _ZERO3
        if isinstance(demand, TorqueSetpoint):
            return demand.thrust, demand.tau
        f, eta_d, eta_dot_d = demand
        self.flown = (eta_d, eta_dot_d)
        return f, self._attitude_law(eta_d, eta_dot_d)

    def _demand(self):
        """What the mode asks of the attitude loop: (f, eta_d, eta_dot_d), a TorqueSetpoint to
        apply as is, or None for idle (no thrust, no torque)."""
        sp = self.setpoint
        if self.mode is Mode.OFFBOARD and sp is not None:
            if isinstance(sp, TorqueSetpoint):
                return sp
            if isinstance(sp, AttitudeSetpoint):
                return self._attitude_demand(sp) if self.ap is None else self.ap.attitude_demand(self, sp)
            return self._position_demand(sp.target, sp.yaw_rate)
        if self.ap is not None and self.mode is Mode.AUTO_LOITER and self.ap.level_hold(self):
            return self.ap.level_demand(self)   # ArduCopter's ALT_HOLD
        if self.mode.is_auto and self._nav is not None:
            if self.plant.on_ground and (self.landing() or self._rtl_phase == "landed"
                                         and self.mode is Mode.AUTO_RTL):
                if math.hypot(*self.plant.x[6:8]) > LANDED_XY_SPEED:
                    # down but rolling: PX4's land detector does not call it landed while it
                    # moves, so its velocity loop still acts: on wheels, that brakes it
                    return self._position_demand(_BRAKE, math.nan)
                # landed: no thrust until disarmed; the attitude loop keeps it level
                return 0.0, np.array([self.plant.x[3], 0.0, 0.0]), _ZERO3
            return self._position_demand(self._nav, math.nan)
        return None

    def _attitude_demand(self, sp):
        if sp.rates is None:
            return sp.thrust, sp.eta_d, _ZERO3
        eta_dot_d = frames.euler_rates_from_body_rates(self._eta_ref if not sp.attitude else sp.eta_d,
                                                       sp.rates)
        if sp.attitude:
            return sp.thrust, sp.eta_d, eta_dot_d
        return sp.thrust, self._eta_ref, eta_dot_d

    def _position_demand(self, target, yaw_rate):
        if self._stale or self.plant.steps % self.pos_div == 0:
            if math.isfinite(target.yaw):
                self._yaw_ref = target.yaw
            elif math.isfinite(yaw_rate):
                self._yaw_ref += yaw_rate * self.pos_div * self.plant.dt
            p = self.plant
            # the autopilot knows the config's mass, not the true one (sitl.mass_scale)
            self._pos_out = position.control(p.x, target, self._yaw_ref, p.on_ground,
                                             self.cfg.vehicle.m, p.g, p.thrust_max)
        f, eta_d = self._pos_out
        return f, eta_d, _ZERO3

    def _attitude_law(self, eta_d, eta_dot_d):
        """The paper's attitude law at attitude.rate_hz (torque held between updates). A moving
        reference (body-rate setpoints) is integrated at the same rate."""
        if self.cascade is not None:  # the realistic profile: PX4's cascade tracks eta_d
            return self.cascade.torque(self.plant, eta_d)
        if self._stale or self.plant.steps % self.att_div == 0:
            x = self.plant.x
            sp = self.setpoint
            if (self.mode is Mode.OFFBOARD and isinstance(sp, AttitudeSetpoint)
                    and sp.rates is not None and not sp.attitude):
                self._eta_ref = self._eta_ref + eta_dot_d * (self.att_div * self.plant.dt)
                self._eta_ref[0] = math.remainder(self._eta_ref[0], 2 * math.pi)
            self._tau = attitude_torque(x[3:6].copy(), x[9:12].copy(), np.asarray(eta_d, dtype=float),
                                        np.asarray(eta_dot_d, dtype=float), self.J, self.k_eta,
                                        self.k_eta_dot)
            self._stale = False
        return self._tau

    def _collision_events(self):
        # the plant says what it is in: the inflated cylinders (paper) or a contact (MuJoCo)
        return [Event("collision", f"collision with obstacle {i}", i, float(c))
                for i, c in self.plant.touching()]
