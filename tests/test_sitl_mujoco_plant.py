"""The MuJoCo plant (sitl.plant = "mujoco", sitl/mujoco_plant.py) against first principles.

The tests that step MuJoCo need the optional extra (`pip install 'twdrone-mav[mujoco]'`, which the
`test` extra includes); the ones about the seam (the frame conversion, the default path never
importing mujoco, the clear error without it) run without it.
"""
import dataclasses
import importlib.util
import math
import subprocess
import sys

import numpy as np
import pytest

from twdrone_mav.model import frames
from twdrone_mav.model.dynamics import psi_matrix, rotation
from twdrone_mav.settings import ConfigError, load_config
from twdrone_mav.sitl import mujoco_plant as mp

needs_mujoco = pytest.mark.skipif(importlib.util.find_spec("mujoco") is None,
                                  reason="the [mujoco] extra is not installed")
Z3 = np.zeros(3)


def make(cfg, obstacles=(), effects=None, **state):
    x0 = np.zeros(12)
    idx = {"x": 0, "z": 2, "psi": 3, "theta": 4, "phi": 5, "vx": 6, "vy": 7, "vz": 8}
    for k, v in state.items():
        x0[idx[k]] = v
    return mp.MujocoPlant(cfg.vehicle, obstacles, dt=0.001, x0=x0, effects=effects)


def test_state_conversion_round_trip():
    rng = np.random.default_rng(1)
    r = 0.14
    for _ in range(200):
        x = rng.uniform(-1, 1, 12)
        x[3] = rng.uniform(-math.pi, math.pi)
        x[4] = rng.uniform(-1.4, 1.4)
        qpos, qvel = mp.from_state(x, r)
        assert qpos[2] == pytest.approx(x[2] + r)
        np.testing.assert_allclose(mp.to_state(qpos, qvel, r), x, atol=1e-12)
        # the kernel's ZYX is frames.quaternion_to_euler's, rates are Phi(eta) omega_body
        np.testing.assert_allclose(mp.to_state(qpos, qvel, r)[3:6],
                                   frames.quaternion_to_euler(qpos[3:7]), atol=1e-12)
        np.testing.assert_allclose(mp.to_state(qpos, qvel, r)[9:12],
                                   frames.euler_rates_from_body_rates(x[3:6], qvel[3:6]), atol=1e-12)


def test_yaw_stays_continuous_across_pi():
    """MuJoCo's quaternion knows yaw modulo 2 pi; the reported yaw goes on past pi like the
    paper plant's."""
    x = np.zeros(12)
    x[3] = math.pi - 0.01
    prev = x[3]
    x[3] = math.pi + 0.02           # the quaternion reads this as -pi + 0.02
    qpos, qvel = mp.from_state(x, 0.14)
    assert mp.to_state(qpos, qvel, 0.14)[3] == pytest.approx(-math.pi + 0.02)
    assert mp.to_state(qpos, qvel, 0.14, psi_prev=prev)[3] == pytest.approx(math.pi + 0.02)


def test_wheel_clearance_from_geometry():
    # level: the wheel's bottom is r below the axle; rolled by phi: the lower wheel's rim corner
    assert mp.wheel_clearance(0.14, 0.0, 0.35, 0.14, 0.01) == pytest.approx(0.0)
    phi = 0.1
    low = 0.14 - 0.175 * math.sin(phi) - 0.14 * math.cos(phi) - 0.01 * math.sin(phi)
    assert mp.wheel_clearance(0.14, math.sin(phi), 0.35, 0.14, 0.01) == pytest.approx(low)


def test_restitution_damping_ratio():
    # a spring-damper released at impact speed v leaves at e v: zeta from e, and back
    for e in (0.1, 0.5, 0.9):
        z = mp.damping_ratio(e)
        assert math.exp(-z * math.pi / math.sqrt(1 - z * z)) == pytest.approx(e)


def test_the_default_path_never_imports_mujoco():
    code = ("import sys, numpy as np\n"
            "from twdrone_mav.settings import load_config\n"
            "from twdrone_mav.sitl.vehicle import Vehicle\n"
            "v = Vehicle(load_config()); v.advance(5)\n"
            "assert type(v.plant).__name__ == 'Plant'\n"
            "assert 'mujoco' not in sys.modules, 'the paper plant imported mujoco'\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def test_without_the_extra_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)   # import mujoco -> ImportError
    cfg = load_config(overrides=['sitl.plant="mujoco"'])
    from twdrone_mav.sitl.vehicle import Vehicle
    with pytest.raises(ConfigError, match=r"sitl.plant.*pip install 'twdrone-mav\[mujoco\]'"):
        Vehicle(cfg)


def test_plant_key_is_validated():
    with pytest.raises(ConfigError, match="sitl.plant"):
        load_config(overrides=['sitl.plant="bullet"'])


@needs_mujoco
def test_mass_and_inertia_add_up_to_the_vehicle(cfg):
    """One step of body torque from rest in the air, tilted: omega = tau dt / J about that body
    axis only (no gyroscopic term at rest), and the model's total mass is m."""
    v = cfg.vehicle
    p = make(cfg, z=1.0)
    assert p.model.body_subtreemass[p._body] == pytest.approx(v.m, rel=1e-12)
    for axis in range(3):
        p = make(cfg, z=1.0, psi=0.7, theta=-0.3, phi=0.2)
        tau = np.zeros(3)
        tau[axis] = 0.5
        p.step(v.m * v.g, tau)
        expected = tau * p.dt / np.asarray(v.J)
        np.testing.assert_allclose(p.body_rates(), expected, rtol=1e-9, atol=1e-12)


@needs_mujoco
def test_conversion_agrees_with_mujoco_kinematics(cfg):
    """MuJoCo's own frame orientation and world angular velocity equal the reported eta's
    R(eta) and R Psi(eta) eta_dot: the conversion reads MuJoCo's conventions right."""
    mj = mp.import_mujoco()
    p = make(cfg, z=1.0, psi=0.7, theta=-0.3, phi=0.2)
    p.step(cfg.vehicle.m * cfg.vehicle.g, np.array([0.3, -0.2, 0.1]))
    p.step(cfg.vehicle.m * cfg.vehicle.g, np.array([0.3, -0.2, 0.1]))
    mj.mj_forward(p.model, p.data)
    R = rotation(p.x[3:6])
    np.testing.assert_allclose(p.data.xmat[p._body].reshape(3, 3), R, atol=1e-12)
    vel = np.zeros(6)   # [angular, linear], world frame
    mj.mj_objectVelocity(p.model, p.data, mj.mjtObj.mjOBJ_BODY, p._body, vel, 0)
    np.testing.assert_allclose(vel[0:3], R @ psi_matrix(p.x[3:6]) @ p.x[9:12], atol=1e-12)
    np.testing.assert_allclose(vel[3:6], p.x[6:9], atol=1e-12)
    np.testing.assert_allclose(p.data.xpos[p._body] - [0, 0, p.radius], p.x[0:3], atol=1e-12)


@needs_mujoco
def test_free_fall(cfg):
    """MuJoCo's semi-implicit Euler: v_n = -g n dt, z_n = z0 - g dt^2 n (n + 1) / 2, within
    g t dt / 2 of the exact parabola."""
    g, z0 = cfg.vehicle.g, 1.0
    p = make(cfg, z=z0)
    for n in range(1, 301):
        p.step(0.0, Z3)
        assert p.x[8] == pytest.approx(-g * n * p.dt, abs=1e-9)
        assert p.x[2] == pytest.approx(z0 - g * p.dt ** 2 * n * (n + 1) / 2, abs=1e-9)
        assert abs(p.x[2] - (z0 - 0.5 * g * p.t ** 2)) <= 0.5 * g * p.t * p.dt + 1e-9
    assert not p.on_ground and p.touchdowns == 0


@needs_mujoco
def test_hover_stays_put(cfg):
    m, g = cfg.vehicle.m, cfg.vehicle.g
    p = make(cfg, z=1.0, psi=0.4)
    for _ in range(2000):
        p.step(m * g, Z3)
    x0 = make(cfg, z=1.0, psi=0.4).x
    np.testing.assert_allclose(p.x, x0, atol=1e-9)
    assert p.flight_time == pytest.approx(2.0) and p.ground_time == 0.0


@needs_mujoco
@pytest.mark.parametrize("command", ["thrust pulses", "yawing"])
def test_light_load_stays_on_the_ground(cfg, command):
    """Thrust pulses just over m g (3 ms: the wheels rise a few micrometres), or yawing on the
    spot: MuJoCo's contact list flickers, yet the vehicle is on the ground throughout (within
    GROUND_TOLERANCE), with no touchdowns counted."""
    m, g = cfg.vehicle.m, cfg.vehicle.g
    p = make(cfg, vx=0.5)
    for n in range(2000):
        if command == "yawing":
            p.step(0.5 * m * g, np.array([0.0, 0.0, 0.3 * math.sin(0.02 * n)]))
        else:
            p.step(m * g * (1.05 if n % 20 < 3 else 0.9), Z3)
        assert p.on_ground and p.x[2] < 1e-3
    assert p.touchdowns == 0 and p.flight_time == 0.0


@needs_mujoco
def test_drop_settles_on_the_wheels(cfg):
    """From 0.3 m: the wheels hit at sqrt(2 g h), the rebound is below the impact speed, and the
    frame comes to rest at the wheel radius (reported xi_z = 0 within a contact's millimetre)."""
    g = cfg.vehicle.g
    p = make(cfg, z=0.3)
    v_in = None
    for _ in range(3000):
        vz = p.x[8]
        p.step(0.0, Z3)
        if v_in is None and p.on_ground:
            v_in = -vz
    assert v_in == pytest.approx(math.sqrt(2 * g * 0.3), abs=g * 0.002)
    assert p.on_ground and p.touchdowns >= 1
    assert p.data.qpos[2] == pytest.approx(0.5 * cfg.vehicle.d, abs=1e-3)
    assert abs(p.x[2]) < 1e-3 and abs(p.x[8]) < 1e-3
    np.testing.assert_allclose(p.x[3:6], 0.0, atol=1e-6)   # level, no roll or yaw from the bounce


@needs_mujoco
def test_rolling_keeps_its_speed(cfg):
    """On its passive wheels, with no thrust and no torque: 1 m/s for 2 s covers 2 m, on a
    straight line, on the ground all the time."""
    p = make(cfg, vx=math.cos(0.3), vy=math.sin(0.3), psi=0.3)
    for _ in range(2000):
        p.step(0.0, Z3)
    heading = np.array([math.cos(0.3), math.sin(0.3)])
    assert p.x[0:2] @ heading == pytest.approx(2.0, abs=2e-3)
    assert p.x[6:8] @ heading == pytest.approx(1.0, abs=1e-3)
    assert abs(p.x[0:2] @ [-heading[1], heading[0]]) < 1e-3   # no side slip
    assert p.on_ground and p.touchdowns == 0 and p.flight_time == 0.0
    assert p.x[3] == pytest.approx(0.3, abs=1e-3)


@needs_mujoco
def test_rolling_resistance_decelerates_at_c_rr_g():
    """The realistic profile's rolling resistance on MuJoCo's ground: v(t) = v0 - c_rr g t."""
    from twdrone_mav.sitl.effects import Effects
    cfg = load_config(overrides=["sitl.rolling_resistance=0.05"])
    effects = Effects(cfg, 0.001)
    p = make(cfg, effects=effects, vx=1.0)
    for _ in range(1000):
        p.step(0.0, Z3)
    # the wheels' spin is part of the rolling mass: m_eff = m + 2 I_axle / r^2
    v = cfg.vehicle
    mw = mp.WHEEL_MASS_FRACTION * v.m
    m_eff = v.m + 2 * 0.5 * mw
    assert p.x[6] == pytest.approx(1.0 - 0.05 * v.m * v.g / m_eff * 1.0, abs=2e-3)


@needs_mujoco
def test_an_obstacle_is_a_contact(cfg):
    """Rolling at 1 m/s into a post: the contact stops the frame at the post's surface (a
    physical obstacle, not a count), and it is one collision, with the obstacle's index."""
    post = dataclasses.replace(cfg.scenario.obstacles[0], center=(0.5, 0.0, 0.0), radius=0.05,
                               axis=(0.0, 0.0, 1.0), length=0.0)
    other = dataclasses.replace(post, center=(5.0, 3.0, 0.0))
    p = make(cfg, obstacles=(other, post), vx=1.0)
    front = 0.6 * p.radius          # the frame plate's half length (model_xml)
    entered, touched, x_max = 0, set(), 0.0
    for _ in range(1500):
        entered += p.step(0.0, Z3)
        touched.update(i for i, _ in p.touching())
        x_max = max(x_max, p.x[0])
    assert x_max < 0.5 - 0.05 - front + 0.005
    assert p.x[6] < 0.5                  # it lost most of its speed in the impact
    assert entered >= 1 and p.collisions == entered and touched == {1}
    assert p.min_clearance[1] < 0.0      # and the paper's measure agrees: inside the inflation


@needs_mujoco
@pytest.mark.parametrize("shape", ["box", "sphere"])
def test_a_box_or_a_sphere_is_a_contact_too(cfg, shape):
    """The same roll into a wall (a box turned 90 deg: its local x along the world y) or a ball:
    stopped at its surface, one collision with its index."""
    from twdrone_mav.settings import Obstacle
    if shape == "box":
        ob = Obstacle(type="box", center=(0.55, 0.0, 0.3), size=(2.0, 0.1, 0.6), yaw=math.pi / 2)
        surface = 0.5
    else:
        ob = Obstacle(type="sphere", center=(0.6, 0.0, 0.0), radius=0.1)
        surface = 0.5
    p = make(cfg, obstacles=(ob,), vx=1.0)
    front = 0.6 * p.radius
    entered, touched, x_max = 0, set(), 0.0
    for _ in range(1500):
        entered += p.step(0.0, Z3)
        touched.update(i for i, _ in p.touching())
        x_max = max(x_max, p.x[0])
    assert x_max < surface - front + 0.01
    assert entered >= 1 and p.collisions == entered and touched == {0}


@pytest.fixture
def make_peers():
    from helpers.mavlink_peers import PATIENT, peers
    yield from peers(PATIENT)


@needs_mujoco
def test_lockstep_over_mavlink_climbs_lands_and_collides(make_peers):
    """The same MAVLink vehicle on MuJoCo, in lockstep: armed in OFFBOARD it climbs on thrust,
    lands on none (EXTENDED_SYS_STATE says so), and flying into a bar is a collision event and a
    count in the truth file, which names the plant."""
    import twdrone_mav.sitl.server as server_mod
    from twdrone_mav.sitl.modes import Mode
    from twdrone_mav.sitl.vehicle_io import Result
    mavlink = server_mod.mavlink
    # a horizontal bar 0.6 m up across the climb (paper coordinates)
    cfg = load_config(overrides=['sitl.plant="mujoco"', "scenario.obstacles=[{center = [0.0, 0.0, 0.6], "
                                 "axis = [0.0, 1.0, 0.0], radius = 0.05}]", "scenario.goal=[3.0, 0.0, 0.0]"])
    s, c = make_peers(cfg, lockstep=True)
    step = lambda thrust: c.step(lambda: c.attitude(thrust), cfg.planner.dt)  # noqa: E731
    assert c.heartbeat() is not None
    for _ in range(3):
        step(0.0)
    assert c.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == Result.ACCEPTED
    assert c.set_mode(Mode.OFFBOARD) == Result.ACCEPTED
    for _ in range(150):
        got = step(0.65)
        if s.server.truth()["collisions"]:
            break
    else:
        pytest.fail("never reached the bar")
    assert got["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_IN_AIR
    assert c.wait_text("collision with obstacle 0", 5.0) is not None
    z_hit = -got["LOCAL_POSITION_NED"].z
    assert z_hit < 0.6 - 0.05   # stopped below the bar by the contact (the top of the frame)
    for _ in range(200):
        got = step(0.0)
        if got["EXTENDED_SYS_STATE"].landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND:
            break
    else:
        pytest.fail("did not land")
    truth = s.server.truth()
    assert truth["plant"] == "mujoco" and truth["on_ground"] and truth["touchdowns"] >= 1
    assert truth["collisions"] >= 1 and truth["max_altitude"] < 0.6
    assert truth["counters"]["handler_errors"] == 0


def test_an_in_process_sweep_refuses_the_mujoco_plant(tmp_path):
    """In process the sweep flies the paper's plant: asking for MuJoCo there is an error before
    anything runs, not a silent paper run."""
    from twdrone_mav.cli import build_parser
    from twdrone_mav.tools.sweep import main_sweep
    args = build_parser().parse_args(["sweep", "--seeds", "0", "--set", 'sitl.plant="mujoco"',
                                      "--out", str(tmp_path)])
    with pytest.raises(ConfigError, match="sitl.plant = 'mujoco'.*needs --mavlink"):
        main_sweep(args)
    assert not (tmp_path / "results.jsonl").exists() or not (tmp_path / "results.jsonl").read_text()
