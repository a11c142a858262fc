"""A second, independent physics engine for the SITL: the two-wheeled drone in MuJoCo.

sitl.plant = "mujoco" (docs/sitl.md, "The MuJoCo plant"). The vehicle is an MJCF model made from
[vehicle] (`model_xml`): a frame body on a free joint and two passive wheels of diameter d on
hinges at +-l/2 along the body y axis, whose masses and inertias add up to m and J exactly. The
rotor thrust (along body z) and the body torque enter as an external wrench on the frame, with
the effects' external force (wind, rolling resistance); gravity is MuJoCo's. The ground is a plane
with MuJoCo's soft contact and friction (none of the paper's constraint equations), and every
obstacle is a MuJoCo geom: a collision is a contact between the vehicle and that geom.

Frames: MuJoCo's world is z-up like the paper's NWU, body axes FLU. The paper's xi is the CoG with
xi_z = 0 when both wheels stand on the ground, so MuJoCo's world is the paper's raised by the
wheel radius r (the floor is at paper z = -r, obstacles are placed at their paper centre + r).
`to_state` / `from_state` are the one place that converts: MuJoCo's free joint holds
qpos = [position (world), quaternion w x y z (body -> world)], qvel = [linear velocity (world),
angular velocity (body frame)]; the SITL's state is [xi, eta = (psi, theta, phi) ZYX, xi_dot,
eta_dot] with eta_dot = Phi(eta) omega_body.

Only this module imports mujoco (an optional extra), and only when such a plant is built.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from twdrone_mav.model import frames
from twdrone_mav.model.dynamics import GROUND_TOLERANCE, phi_matrix, rotation, wrap_angle
from twdrone_mav.model.obstacles import box_axes
from twdrone_mav.settings_loader import ConfigError

from .plant import Plant

_NO_FORCE = np.zeros(3)
INSTALL_HINT = "pip install 'twdrone-mav[mujoco]'"
WHEEL_MASS_FRACTION = 0.01  # each wheel's share of m (the frame keeps the rest)
WHEEL_HALF_WIDTH = 0.01     # m
FRAME_HALF_HEIGHT = 0.02    # m, the plate between the wheels
FRICTION = 1.0              # sliding friction of the tyres and the frame (rubber on a hard floor)
CONTACT_TIMECONST = 0.005   # s, MuJoCo's contact stiffness (solref[0]; >= 2 plant steps)
INFINITE_HALF_LENGTH = 50.0  # m: an infinite cylinder as a capsule this long either side


def import_mujoco():
    try:
        import mujoco
    except ImportError as exc:
        raise ConfigError(f'sitl.plant = "mujoco" needs the MuJoCo package, which is not '
                          f'installed: {INSTALL_HINT}') from exc
    return mujoco


def damping_ratio(e: float) -> float:
    """The contact's damping ratio whose free spring-damper bounce has restitution e:
    e = exp(-zeta pi / sqrt(1 - zeta^2))."""
    if e <= 0.0:
        return 1.0
    ln = -math.log(min(e, 0.999))
    return ln / math.sqrt(math.pi ** 2 + ln * ln)


def _v(*c):
    return " ".join(repr(float(v)) for v in c)   # exact: the masses add up to m


def model_xml(vehicle, obstacles, dt: float) -> str:
    """The MJCF model of the vehicle, the floor and the obstacles (paper coordinates + r e_z)."""
    m, (jx, jy, jz), d, l = vehicle.m, vehicle.J, vehicle.d, vehicle.l
    r, w = 0.5 * d, WHEEL_HALF_WIDTH
    mw = WHEEL_MASS_FRACTION * m
    axle = 0.5 * mw * r * r                               # solid disc about its axle
    diam = 0.25 * mw * r * r + mw * (2 * w) ** 2 / 12.0   # ... about a diameter
    off = mw * (0.5 * l) ** 2                             # parallel axis, wheel at +-l/2
    # the hinges leave the wheels' spin out of the frame's pitch, so the frame keeps all of Jy;
    # about x and z the wheels turn with the frame and take their share of Jx and Jz
    frame = (jx - 2 * (diam + off), jy, jz - 2 * (diam + off))
    a, b, c = frame
    if min(frame) <= 0 or a + b < c or b + c < a or a + c < b:
        raise ConfigError(f"vehicle.J = {list(vehicle.J)} leaves the MuJoCo frame no valid inertia "
                          f"once the wheels' share is taken ({[round(v, 6) for v in frame]}): "
                          "a physical inertia needs Jx + Jy >= Jz and its permutations")
    zeta = damping_ratio(vehicle.e)
    plate = (0.6 * r, max(0.5 * l - 2 * w, 0.01), FRAME_HALF_HEIGHT)
    geoms = []
    for i, ob in enumerate(obstacles):
        centre = np.asarray(ob.center, dtype=float) + [0.0, 0.0, r]
        if ob.type == "sphere":
            geoms.append(f'<geom name="obstacle{i}" type="sphere" size="{_v(ob.radius)}" '
                         f'pos="{_v(*centre)}" rgba="0.8 0.3 0.3 1"/>')
            continue
        if ob.type == "box":   # its local x and y axes (MuJoCo's xyaxes), half sizes
            z, x = (np.asarray(a) for a in box_axes(ob.yaw, ob.pitch, ob.roll))
            y = np.cross(z, x)
            geoms.append(f'<geom name="obstacle{i}" type="box" size="{_v(*(0.5 * np.asarray(ob.size)))}" '
                         f'pos="{_v(*centre)}" xyaxes="{_v(*x, *y)}" rgba="0.8 0.3 0.3 1"/>')
            continue
        axis = np.asarray(ob.axis, dtype=float)
        axis = axis / np.linalg.norm(axis)
        half = 0.5 * ob.length if ob.length > 0 else INFINITE_HALF_LENGTH
        kind = "cylinder" if ob.length > 0 else "capsule"
        p0, p1 = centre - half * axis, centre + half * axis
        geoms.append(f'<geom name="obstacle{i}" type="{kind}" size="{_v(ob.radius)}" '
                     f'fromto="{_v(*p0, *p1)}" rgba="0.8 0.3 0.3 1"/>')
    wheels = []
    for side, y in (("left", 0.5 * l), ("right", -0.5 * l)):
        wheels.append(f"""
      <body name="wheel_{side}" pos="0 {_v(y)} 0">
        <joint name="axle_{side}" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 0" mass="{_v(mw)}" diaginertia="{_v(diam, axle, diam)}"/>
        <geom name="wheel_{side}" type="cylinder" size="{_v(r, w)}" zaxis="0 1 0"/>
      </body>""")
    return f"""<mujoco model="twdrone">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{_v(dt)}" gravity="0 0 {_v(-vehicle.g)}" integrator="implicitfast"/>
  <default>
    <geom friction="{_v(FRICTION)} 0.005 0.0001" solref="{_v(CONTACT_TIMECONST, zeta)}"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 1"/>
    {"".join(geoms)}
    <body name="frame" pos="0 0 {_v(r)}">
      <freejoint name="frame"/>
      <inertial pos="0 0 0" mass="{_v(m - 2 * mw)}" diaginertia="{_v(*frame)}"/>
      <geom name="frame" type="box" size="{_v(*plate)}"/>{"".join(wheels)}
    </body>
  </worldbody>
</mujoco>
"""


def wheel_clearance(z, R_zy, l, r, w):
    """Height of the lower wheel's lowest point above the floor, for the axle centre at height z
    and the body y axis's world z component R_zy: a wheel (a cylinder of radius r, half width w,
    axis tilted by R_zy from the horizontal) at z +- R_zy l / 2."""
    a = abs(R_zy)
    return z - 0.5 * l * a - r * math.sqrt(max(1.0 - a * a, 0.0)) - w * a


def to_state(qpos, qvel, r, psi_prev=None):
    """MuJoCo's (qpos, qvel) of the frame's free joint -> the SITL's 12-state (paper frame).

    psi_prev: the last reported yaw, so that yaw stays continuous like the paper plant's (MuJoCo's
    quaternion gives it only modulo 2 pi)."""
    out = np.empty(12)
    _to_state(qpos, qvel, r, math.nan if psi_prev is None else psi_prev, out)
    return out


@njit(cache=True)
def _to_state(qpos, qvel, r, psi_prev, x):
    """to_state into x (numba: it runs every plant step). eta is frames.quaternion_to_euler's
    ZYX of the quaternion, eta_dot = Phi(eta) omega_body."""
    x[0], x[1], x[2] = qpos[0], qpos[1], qpos[2] - r
    w, a, b, c = qpos[3], qpos[4], qpos[5], qpos[6]
    n = math.sqrt(w * w + a * a + b * b + c * c)
    w, a, b, c = w / n, a / n, b / n, c / n
    sin_theta = min(max(2.0 * (w * b - c * a), -1.0), 1.0)
    psi = math.atan2(2.0 * (w * c + a * b), 1.0 - 2.0 * (b * b + c * c))
    if psi_prev == psi_prev:   # not NaN
        psi = psi_prev + wrap_angle(psi - psi_prev)
    x[3] = psi
    x[4] = math.asin(sin_theta)
    x[5] = math.atan2(2.0 * (w * a + b * c), 1.0 - 2.0 * (a * a + b * b))
    x[6], x[7], x[8] = qvel[0], qvel[1], qvel[2]          # world frame
    if abs(math.cos(x[4])) < 1e-9:                          # Phi is singular at theta = +-pi/2
        x[9] = x[10] = x[11] = 0.0
        return
    P = phi_matrix(x[3:6])                                  # body-frame rates -> eta_dot
    for i in range(3):
        x[9 + i] = P[i, 0] * qvel[3] + P[i, 1] * qvel[4] + P[i, 2] * qvel[5]


VEHICLE, OTHER = -1, -2   # geom kinds besides an obstacle's index (>= 0)


@njit(cache=True)
def _obstacle_depths(geom, dist, kind, depth):
    """depth[i] = the deepest contact distance (<= 0) between the vehicle and obstacle i, +inf
    where none; True when there is any."""
    depth[:] = np.inf
    found = False
    for k in range(geom.shape[0]):
        a, b = kind[geom[k, 0]], kind[geom[k, 1]]
        ob = b if a == VEHICLE else a if b == VEHICLE else -1
        if ob >= 0:
            depth[ob] = min(depth[ob], min(dist[k], 0.0))
            found = True
    return found


@njit(cache=True)
def _wrench(eta, f, tau, f_ext, out):
    """The world-frame [force, torque] on the frame: thrust f along body z plus f_ext, and the
    body torque tau rotated into the world."""
    R = rotation(eta)
    for i in range(3):
        out[i] = f * R[i, 2] + f_ext[i]
        out[3 + i] = R[i, 0] * tau[0] + R[i, 1] * tau[1] + R[i, 2] * tau[2]


def from_state(x, r):
    """The inverse of to_state: (qpos[0:7], qvel[0:6]) of the free joint for the 12-state x."""
    qpos = np.empty(7)
    qpos[0:3] = x[0:3]
    qpos[2] += r
    qpos[3:7] = frames.euler_to_quaternion(x[3], x[4], x[5])
    qvel = np.empty(6)
    qvel[0:3] = x[6:9]
    qvel[3:6] = frames.body_rates_from_euler_rates(x[3:6], x[9:12])
    return qpos, qvel


class MujocoPlant(Plant):
    """Plant's interface (sitl/plant.py) on MuJoCo: `step(f, tau)`, `x`, `on_ground`, the counts.

    on_ground: a wheel's lowest point is within model.dynamics.GROUND_TOLERANCE of the floor
    (`wheel_clearance`; the frame plate lies inside the wheels' reach, so only a wheel can touch
    it): a wheel that skims the floor with almost no load (thrust near m g) stays on the ground,
    as in the paper's plant, instead of chattering in and out of MuJoCo's contact list.
    collisions: entries into contact with any obstacle geom; min_clearance keeps the paper's
    measure (the CoG against the inflated cylinders) so that the two plants' tables compare.
    """

    def __init__(self, vehicle, obstacles=(), dt=0.001, x0=None, effects=None):
        mj = self._mj = import_mujoco()
        self.radius, self._axle_length = 0.5 * vehicle.d, vehicle.l
        try:
            self.model = mj.MjModel.from_xml_string(model_xml(vehicle, obstacles, dt))
        except ValueError as exc:   # MuJoCo's compiler refuses the model
            raise ConfigError(f"sitl.plant = \"mujoco\": MuJoCo refuses the vehicle model: {exc}") from exc
        self.data = mj.MjData(self.model)
        model = self.model
        self._body = model.body("frame").id
        # views into MuJoCo's buffers (they never move): the free joint's state, the wrench
        self._qpos, self._qvel = self.data.qpos, self.data.qvel
        self._xfrc = self.data.xfrc_applied[self._body]
        # per geom: VEHICLE, an obstacle's index, or OTHER (the floor)
        self._geom_kind = np.full(model.ngeom, OTHER, dtype=np.int64)
        for name in ("frame", "wheel_left", "wheel_right"):
            self._geom_kind[model.geom(name).id] = VEHICLE
        for i in range(len(obstacles)):
            self._geom_kind[model.geom(f"obstacle{i}").id] = i
        self._depth = np.zeros(len(obstacles))
        self._wheel_dofs = [model.joint(f"axle_{s}").dofadr[0] for s in ("left", "right")]
        x = np.zeros(12) if x0 is None else np.array(x0, dtype=float)
        qpos, qvel = from_state(x, self.radius)
        self.data.qpos[0:7], self.data.qvel[0:6] = qpos, qvel
        # wheels rolling without slip at the start's forward speed
        v = math.cos(x[3]) * x[6] + math.sin(x[3]) * x[7]
        for dof in self._wheel_dofs:
            self.data.qvel[dof] = v / self.radius
        self._touching: list[tuple[int, float]] = []
        self._contacts()
        super().__init__(vehicle, obstacles, dt, x, effects=effects)

    def _contacts(self):
        """Kinematics and collision of the present state (MuJoCo's mj_step1); sets on_ground and
        the obstacles in contact."""
        self._mj.mj_step1(self.model, self.data)
        q = self._qpos
        R_zy = 2.0 * (q[5] * q[6] + q[3] * q[4])   # R[2, 1] of the quaternion [w x y z]
        self._ground = wheel_clearance(q[2], R_zy, self._axle_length, self.radius,
                                       WHEEL_HALF_WIDTH) <= GROUND_TOLERANCE
        self._touching = []
        n = self.data.ncon
        if n and len(self._depth):
            contact = self.data.contact
            if _obstacle_depths(contact.geom[:n], contact.dist[:n], self._geom_kind, self._depth):
                self._touching = [(i, float(c)) for i, c in enumerate(self._depth) if c <= 0.0]

    def step(self, f, tau):
        """Advance one plant step; returns True when this step came into contact with an obstacle."""
        f, tau, f_ext = self._inputs(f, tau)
        _wrench(self.x[3:6], f, tau, f_ext, self._xfrc)
        was_ground = self.on_ground
        self._mj.mj_step2(self.model, self.data)
        self._contacts()
        x = np.empty(12)
        _to_state(self._qpos, self._qvel, self.radius, self.x[3], x)
        self.x = x
        self.on_ground = self._ground
        self.touchdowns += int(self.on_ground and not was_ground)
        return self._account(was_ground)

    def _start_contact(self):
        return self._ground

    def touching(self):
        """[(obstacle index, deepest contact distance <= 0)] of the obstacle geoms in contact."""
        return list(self._touching)
