"""Writes config/maps/room.stl, the bundled room (config/maps/room.toml), from boxes with trimesh:
outer walls 2.5 m high, a wall across the room with a door (1 m wide, 2 m high, beside the
start-goal line), a table (top 0.6 m up on four legs) to drive under and a box across the room
(0.3 m high) to fly over. Every face lies on a multiple of 5 cm, so the map voxelised at 0.05 m is
exact. Run: python benchmarks/room_map.py [OUT.stl]
"""
import sys
from pathlib import Path

import trimesh

# (x0, x1, y0, y1, z0, z1), m
BOXES = [
    (-0.6, -0.5, -1.6, 1.6, 0.0, 2.5),    # the walls round the room
    (5.9, 6.0, -1.6, 1.6, 0.0, 2.5),
    (-0.6, 6.0, -1.6, -1.5, 0.0, 2.5),
    (-0.6, 6.0, 1.5, 1.6, 0.0, 2.5),
    (1.0, 1.1, -1.5, 0.0, 0.0, 2.5),      # the wall across, its door at 0 < y < 1, z < 2
    (1.0, 1.1, 1.0, 1.5, 0.0, 2.5),
    (1.0, 1.1, 0.0, 1.0, 2.0, 2.5),
    (2.0, 3.0, -1.0, 1.0, 0.6, 0.65),     # the table: its top and legs
    (2.0, 2.05, -1.0, -0.95, 0.0, 0.6),
    (2.95, 3.0, -1.0, -0.95, 0.0, 0.6),
    (2.0, 2.05, 0.95, 1.0, 0.0, 0.6),
    (2.95, 3.0, 0.95, 1.0, 0.0, 0.6),
    (4.0, 4.3, -1.5, 1.5, 0.0, 0.3),      # the box across the room, to fly over
]


def room_mesh() -> trimesh.Trimesh:
    parts = []
    for x0, x1, y0, y1, z0, z1 in BOXES:
        box = trimesh.creation.box(extents=(x1 - x0, y1 - y0, z1 - z0))
        box.apply_translation(((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2))
        parts.append(box)
    return trimesh.util.concatenate(parts)


if __name__ == "__main__":
    out = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parents[1] / "config/maps/room.stl")
    room_mesh().export(str(out))
    print(out)
