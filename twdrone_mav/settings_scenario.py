"""The scenario's config sections: [scenario] with its [[scenario.obstacles]] (cylinders, spheres,
boxes and maps, a map turned into boxes on load: expand_maps) and [expect] (what a scenario is
for). Part of settings.Config; re-exported by settings.py.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from .settings_loader import ConfigError, Vec3, all_positive, positive


# the keys of each obstacle type: (required, optional), besides type
OBSTACLE_KEYS = {
    "cylinder": (("center", "axis", "radius"), ("length", "name")),
    "sphere": (("center", "radius"), ("name",)),
    "box": (("center", "size"), ("yaw", "pitch", "roll", "name")),
    "map": (("file",), ("voxel", "origin", "name")),
}


@dataclass(frozen=True)
class Obstacle:
    """One [[scenario.obstacles]] entry; which keys it takes depends on its type (OBSTACLE_KEYS).
    A map is turned into boxes when the config loads (model.maps), so a loaded config's
    obstacles are cylinders, spheres and boxes only."""
    center: Vec3 = None          # cylinder, sphere, box (required)
    axis: Vec3 = None            # cylinder (required)
    radius: float = None         # cylinder, sphere (required)
    type: str = "cylinder"
    length: float = 0.0          # cylinder: 0 = infinite
    size: Vec3 = None            # box: the full sizes along its local x, y, z (required)
    yaw: float = 0.0             # box: rad about z, after pitch about y, after roll about x
    pitch: float = 0.0
    roll: float = 0.0
    file: str = ""               # map: a mesh (.stl .obj .ply) or an occupancy/height grid (.npy)
    voxel: float = 0.05          # map: m, the voxel size it is turned into boxes at
    origin: Vec3 = (0.0, 0.0, 0.0)   # map: where its (0, 0, 0) (a grid's corner) lies
    name: str = ""               # shown in messages and views (a map's boxes: "room.stl box 3")

    def plain_keys(self) -> tuple[str, ...]:
        """The keys written out for this type (to_plain): its own, the unset ones left out."""
        required, optional = OBSTACLE_KEYS.get(self.type, ((), ()))
        return ("type",) + tuple(k for k in required + optional
                                 if getattr(self, k) is not None and (k != "name" or self.name))

    def check(self, key="scenario.obstacles[]"):
        if self.type not in OBSTACLE_KEYS:
            raise ConfigError(f"{key}.type must be one of {', '.join(map(repr, OBSTACLE_KEYS))} "
                              f"(got {self.type!r})")
        required, optional = OBSTACLE_KEYS[self.type]
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in required and value in (None, ""):
                raise ConfigError(f"missing key '{key}.{f.name}' (a {self.type} needs "
                                  f"{', '.join(required)})")
            if f.name != "type" and f.name not in required + optional and value != f.default:
                raise ConfigError(f"{key}.{f.name} is not a key of a {self.type} (its keys: "
                                  f"{', '.join(required + optional)})")
        if self.radius is not None and not self.radius > 0:
            raise ConfigError(f"{key}.radius must be > 0 (got {self.radius})")
        if self.length < 0:
            raise ConfigError(f"{key}.length must be >= 0, 0 meaning infinite (got {self.length})")
        if self.axis is not None and math.hypot(*self.axis) < 1e-9:
            raise ConfigError(f"{key}.axis must be a non-zero vector")
        if self.size is not None:
            all_positive(f"{key}.size", self.size)
        if not self.voxel > 0:
            raise ConfigError(f"{key}.voxel must be > 0 (got {self.voxel})")


@dataclass(frozen=True)
class Scenario:
    start: Vec3 = (0.0, 0.0, 0.0)
    goal: Vec3 = (3.0, 0.5, 0.0)
    accel: float = 0.5
    vmax: float = 0.5
    duration: float = 10.0
    obstacles: tuple[Obstacle, ...] = ()

    def check(self):
        positive(self, "scenario", "accel", "vmax", "duration")
        for i, ob in enumerate(self.obstacles):
            ob.check(f"scenario.obstacles[{i}]")


def expand_maps(scenario: Scenario) -> Scenario:
    """The scenario with each type = "map" obstacle replaced by the boxes its voxels merge into
    (model.maps), named after the map; the other obstacles as they are."""
    if not any(ob.type == "map" for ob in scenario.obstacles):
        return scenario
    from .model.maps import map_boxes   # numpy (and trimesh for a mesh): only for a map
    out = []
    for i, ob in enumerate(scenario.obstacles):
        if ob.type != "map":
            out.append(ob)
            continue
        key = f"scenario.obstacles[{i}]"
        ob.check(key)
        label = ob.name or Path(ob.file).name
        for n, (center, size) in enumerate(map_boxes(ob.file, ob.voxel, ob.origin, key)):
            out.append(Obstacle(type="box", center=center, size=size, name=f"{label} box {n}"))
    return dataclasses.replace(scenario, obstacles=tuple(out))


EXPECTED_BEHAVIOURS = ("", "drive", "fly")


@dataclass(frozen=True)
class Expect:
    """What a scenario is for (config/scenarios/*.toml, `twdrone courses`): the run ignores it;
    every sweep row is judged against it (evidence/expectations.py: expect_met, expect_why).

    behaviour: "drive" (the ground path is open), "fly" (something must be flown over), or ""
    (no expectation).
    """
    behaviour: str = ""
    description: str = ""

    def check(self):
        if self.behaviour not in EXPECTED_BEHAVIOURS:
            raise ConfigError(f"expect.behaviour must be \"drive\", \"fly\" or \"\" "
                              f"(got {self.behaviour!r})")
