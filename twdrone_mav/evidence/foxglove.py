"""Foxglove well-known messages for the 3-D view, as plain JSON-ready dicts.

The schemas are Foxglove's official JSON schemas (MIT), shipped in ``foxglove_schemas/``; the
schema name an MCAP channel uses is the file's ``title`` (``foxglove.SceneUpdate``, ...).
Frames: ``world`` is the paper's NWU z-up world frame, ``base_link`` the body (FLU). Every builder
takes the message time in integer nanoseconds and is a pure function of its arguments.
"""
from __future__ import annotations

import json
import math
from importlib import resources

import numpy as np

from ..model.frames import euler_to_quaternion
from .schema import PATH_TOPIC, POSE_TOPIC, REFERENCE_TOPIC, TF_TOPIC

WORLD_FRAME = "world"
BODY_FRAME = "base_link"
# An infinite cylinder (length 0 in the config) is drawn this long, centred on its centre point.
INFINITE_DRAW_LENGTH = 20.0
_OBSTACLE_COLOR = {"r": 0.85, "g": 0.35, "b": 0.1, "a": 1.0}
_INFLATED_COLOR = {"r": 0.85, "g": 0.35, "b": 0.1, "a": 0.2}
_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def schema_bytes(name: str) -> bytes:
    """The official JSON schema of ``foxglove.<Name>`` (e.g. "foxglove.SceneUpdate"), as bytes."""
    short = name.removeprefix("foxglove.")
    return (resources.files("twdrone_mav.evidence") / "foxglove_schemas" / f"{short}.json").read_bytes()


def schema_title(name: str) -> str:
    return json.loads(schema_bytes(name))["title"]


def time_msg(t_ns: int) -> dict:
    return {"sec": int(t_ns // 1_000_000_000), "nsec": int(t_ns % 1_000_000_000)}


def vector3(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def quaternion_from_eta(eta) -> dict:
    """ZYX eta = [psi, theta, phi] (R = Rz(psi) Ry(theta) Rx(phi)) -> Foxglove {x, y, z, w}."""
    w, x, y, z = euler_to_quaternion(float(eta[0]), float(eta[1]), float(eta[2]))
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


def quaternion_z_to(axis) -> dict:
    """The rotation that takes the local z axis onto ``axis`` (a cylinder's axis is its local z)."""
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    if a[2] < -1.0 + 1e-9:  # anti-parallel: half a turn about x (a cylinder looks the same)
        return {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}
    q = np.array([-a[1], a[0], 0.0, 1.0 + a[2]])  # [x, y, z, w] = [z x a, 1 + z.a], normalised
    q /= np.linalg.norm(q)
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}


def _get(ob, name, default=None):
    return ob.get(name, default) if isinstance(ob, dict) else getattr(ob, name, default)


def cylinder(ob, radius: float, color: dict) -> dict:
    """A config obstacle (dataclass or dict: center, axis, radius, length) as a CylinderPrimitive."""
    length = float(_get(ob, "length", 0.0) or 0.0)
    diameter = 2.0 * radius
    return {
        "pose": {"position": vector3(_get(ob, "center")), "orientation": quaternion_z_to(_get(ob, "axis"))},
        "size": {"x": diameter, "y": diameter, "z": length if length > 0 else INFINITE_DRAW_LENGTH},
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": color,
    }


def cube(ob, grow: float, color: dict) -> dict:
    """A box obstacle (center, size, yaw, pitch, roll) as a CubePrimitive, grown by ``grow`` on
    every side (the inflated box drawn with square edges: the CoG's region has rounded ones)."""
    q = quaternion_from_eta([float(_get(ob, k, 0.0) or 0.0) for k in ("yaw", "pitch", "roll")])
    size = [float(s) + 2.0 * grow for s in _get(ob, "size")]
    return {"pose": {"position": vector3(_get(ob, "center")), "orientation": q},
            "size": vector3(size), "color": color}


def sphere(ob, radius: float, color: dict) -> dict:
    d = 2.0 * radius
    return {"pose": {"position": vector3(_get(ob, "center")), "orientation": dict(_IDENTITY)},
            "size": {"x": d, "y": d, "z": d}, "color": color}


def scene_update(obstacles, t_ns: int, inflation: float = 0.0) -> dict:
    """foxglove.SceneUpdate: one entity per obstacle (``obstacle/<i>``), the solid cylinder, cube
    or sphere plus, when ``inflation`` > 0, the translucent region the CoG must stay out of."""
    entities = []
    for i, ob in enumerate(obstacles):
        kind = _get(ob, "type", "cylinder") or "cylinder"
        prims = {"cubes": [], "spheres": [], "cylinders": []}
        meta = [{"key": "type", "value": kind}]
        if _get(ob, "name"):
            meta.append({"key": "name", "value": str(_get(ob, "name"))})
        if kind == "box":
            prims["cubes"].append(cube(ob, 0.0, _OBSTACLE_COLOR))
            if inflation > 0:
                prims["cubes"].append(cube(ob, inflation, _INFLATED_COLOR))
            meta.append({"key": "size", "value": repr([float(v) for v in _get(ob, "size")])})
        elif kind == "sphere":
            radius = float(_get(ob, "radius"))
            prims["spheres"].append(sphere(ob, radius, _OBSTACLE_COLOR))
            if inflation > 0:
                prims["spheres"].append(sphere(ob, radius + inflation, _INFLATED_COLOR))
            meta.append({"key": "radius", "value": repr(radius)})
        else:
            radius = float(_get(ob, "radius"))
            prims["cylinders"].append(cylinder(ob, radius, _OBSTACLE_COLOR))
            if inflation > 0:
                prims["cylinders"].append(cylinder(ob, radius + inflation, _INFLATED_COLOR))
            length = float(_get(ob, "length", 0.0) or 0.0)
            meta = [{"key": "radius", "value": repr(radius)},
                    {"key": "length", "value": repr(length) if length > 0 else "inf"}]
        entities.append({
            "timestamp": time_msg(t_ns), "frame_id": WORLD_FRAME, "id": f"obstacle/{i}",
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": meta,
            "arrows": [], **prims, "lines": [], "triangles": [], "texts": [], "models": [],
        })
    return {"deletions": [], "entities": entities}


def pose(position, eta=None) -> dict:
    return {"position": vector3(position),
            "orientation": quaternion_from_eta(eta) if eta is not None else dict(_IDENTITY)}


def frame_transform(xi, eta, t_ns: int) -> dict:
    """foxglove.FrameTransform world -> base_link (the body pose in the world frame)."""
    return {"timestamp": time_msg(t_ns), "parent_frame_id": WORLD_FRAME, "child_frame_id": BODY_FRAME,
            "translation": vector3(xi), "rotation": quaternion_from_eta(eta)}


def pose_in_frame(position, eta, t_ns: int) -> dict:
    """foxglove.PoseInFrame in ``world`` (``eta`` None = identity orientation)."""
    return {"timestamp": time_msg(t_ns), "frame_id": WORLD_FRAME, "pose": pose(position, eta)}


def poses_in_frame(positions, t_ns: int) -> dict:
    """foxglove.PosesInFrame in ``world``: a path of positions, orientations along the path's heading.

    Positions are rounded to 1 mm (orientations to 1e-3): this is a picture, and it keeps the log
    small; the exact path is in the cycle record.
    """
    p = np.round(np.asarray(positions, dtype=float).reshape(-1, 3), 3)
    d = np.diff(p[:, :2], axis=0)
    d = np.vstack([d, d[-1:]]) if len(d) else np.zeros((len(p), 2))  # the last pose keeps the heading
    yaw = np.where(np.hypot(d[:, 0], d[:, 1]) > 1e-9, np.arctan2(d[:, 1], d[:, 0]), 0.0)
    qz, qw = np.round(np.sin(0.5 * yaw), 3).tolist(), np.round(np.cos(0.5 * yaw), 3).tolist()
    poses = [{"position": {"x": x, "y": y, "z": z}, "orientation": {"x": 0.0, "y": 0.0, "z": c, "w": w}}
             for (x, y, z), c, w in zip(p.tolist(), qz, qw)]
    return {"timestamp": time_msg(t_ns), "frame_id": WORLD_FRAME, "poses": poses}


def _finite_points(points):
    """points as an (n, 3) float array when there are some and every coordinate is a finite
    number (what _finite asks of each, in numpy: the path has T + 1 of them each cycle); else None."""
    if points is None or not len(points):
        return None
    try:
        arr = np.asarray(points)
    except (TypeError, ValueError):   # ragged
        return None
    if arr.dtype.kind not in "biuf" or arr.ndim != 2 or arr.shape[1] != 3:
        return None   # None, strings or objects among the numbers (dtype object or str)
    arr = arr.astype(float)
    return arr if np.isfinite(arr).all() else None


def _finite(v) -> bool:
    """True for a sequence of finite ints and floats; False for None, NaN, inf or anything else."""
    return v is not None and all(isinstance(c, (int, float)) and math.isfinite(c) for c in v)


def from_cycle(rec: dict, t_ns: int, path_stride: int = 1):
    """(topic, message) pairs of the Foxglove topics one cycle record (record.py) is drawn on.

    A pose is left out when its vectors are missing or not finite. ``path_stride`` > 1 draws the
    path from every path_stride-th planned position and the last one (the live view's thinning).
    """
    state = rec.get("state") or {}
    xi, eta = state.get("xi"), state.get("eta")
    if _finite(xi) and _finite(eta):
        yield TF_TOPIC, frame_transform(xi, eta, t_ns)
        yield POSE_TOPIC, pose_in_frame(xi, eta, t_ns)
    xi_d = (rec.get("reference") or {}).get("xi_d")
    if _finite(xi_d):
        yield REFERENCE_TOPIC, pose_in_frame(xi_d, None, t_ns)
    positions = _finite_points((rec.get("plan") or {}).get("positions"))
    if positions is not None:
        if path_stride > 1:
            positions = np.concatenate([positions[:-1:path_stride], positions[-1:]])
        yield PATH_TOPIC, poses_in_frame(positions, t_ns)
