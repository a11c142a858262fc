"""Maps (model/maps.py): a voxel grid merged into boxes gives back exactly its occupied set with
fewer boxes; a mesh file loads to boxes that cover it; `type = "map"` configs, their errors."""
import math

import numpy as np
import pytest

from twdrone_mav.model.maps import grid_occupancy, map_boxes, merge_boxes
from twdrone_mav.settings import ConfigError, load_config

trimesh = pytest.importorskip("trimesh")


def _refill(shape, boxes):
    """The grid the boxes cover, and the count of boxes covering each voxel."""
    count = np.zeros(shape, dtype=int)
    for lo, hi in boxes:
        count[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] += 1
    return count


def test_a_solid_wall_is_one_box():
    occ = np.zeros((30, 40, 20), dtype=bool)
    occ[10:12, 3:37, 0:18] = True
    assert [(list(lo), list(hi)) for lo, hi in merge_boxes(occ)] == [([10, 3, 0], [12, 37, 18])]


def test_a_wall_with_a_door_is_three_boxes():
    occ = np.zeros((20, 4, 10), dtype=bool)
    occ[:, 1:3, :] = True
    occ[8:12, 1:3, :7] = False   # the door
    assert len(merge_boxes(occ)) == 3


def test_merging_gives_back_the_occupied_set_with_fewer_boxes():
    rng = np.random.default_rng(3)
    occ = np.zeros((24, 20, 12), dtype=bool)
    for _ in range(15):   # overlapping blocks, and some noise
        lo = rng.integers(0, (20, 16, 8))
        hi = lo + rng.integers(1, 8, 3)
        occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = True
    occ |= rng.random(occ.shape) < 0.01
    boxes = merge_boxes(occ)
    count = _refill(occ.shape, boxes)
    np.testing.assert_array_equal(count > 0, occ)   # the same set
    assert count.max() == 1                          # disjoint
    assert len(boxes) < occ.sum() / 4


def _box_mesh(lo, hi):
    box = trimesh.creation.box(extents=np.subtract(hi, lo))
    box.apply_translation(np.add(lo, hi) / 2)
    return box


def test_a_mesh_on_the_grid_loads_to_its_exact_boxes(tmp_path):
    """A table from a mesh (a top and four legs, the legs' tops inside the top: overlapping
    solids count once) gives back its geometry exactly at voxel = 0.05."""
    parts = [((0.0, 0.0, 0.6), (1.0, 0.8, 0.7))]
    parts += [((x, y, 0.0), (x + 0.1, y + 0.1, 0.65)) for x in (0.0, 0.9) for y in (0.0, 0.7)]
    parts.append(((1.5, 0.0, 0.0), (1.6, 0.1, 1.0)))   # a post: the grid reaches above the table
    path = tmp_path / "table.stl"
    trimesh.util.concatenate([_box_mesh(lo, hi) for lo, hi in parts]).export(str(path))
    boxes = map_boxes(str(path), 0.05)
    volume = sum(math.prod(size) for _, size in boxes)
    assert volume == pytest.approx(1.0 * 0.8 * 0.1 + 4 * 0.1 * 0.1 * 0.6 + 0.01, rel=1e-9)
    lo = np.min([np.subtract(c, np.divide(s, 2)) for c, s in boxes], axis=0)
    hi = np.max([np.add(c, np.divide(s, 2)) for c, s in boxes], axis=0)
    np.testing.assert_allclose(lo, (0.0, 0.0, 0.0), atol=1e-9)
    np.testing.assert_allclose(hi, (1.6, 0.8, 1.0), atol=1e-9)
    assert len(boxes) <= 6 + 4


def test_a_mesh_off_the_grid_is_covered_to_a_voxel(tmp_path):
    """A turned box off the grid: every box voxel's centre lies inside the mesh, and every point
    of the mesh more than a voxel's diagonal inside it is covered by a box."""
    mesh = trimesh.creation.box(extents=(0.73, 0.41, 0.37))
    mesh.apply_transform(trimesh.transformations.rotation_matrix(0.5, (0, 0, 1)))
    mesh.apply_translation((0.31, -0.22, 0.5))
    path = tmp_path / "turned.ply"
    mesh.export(str(path))
    voxel = 0.04
    boxes = map_boxes(str(path), voxel, origin=(1.0, 0.0, 0.0))   # origin shifts the map
    rot = trimesh.transformations.rotation_matrix(-0.5, (0, 0, 1))[:3, :3]

    def inside_mesh(p):   # the turned box, analytically (world coordinates, before the origin)
        q = (p - np.array([0.31, -0.22, 0.5])) @ rot.T
        return np.all(np.abs(q) <= np.array([0.73, 0.41, 0.37]) / 2 + 1e-12, axis=-1)

    centres = []
    for c, s in boxes:
        n = np.round(np.divide(s, voxel)).astype(int)
        lo = np.subtract(c, np.divide(s, 2)) - (1.0, 0.0, 0.0)
        g = np.stack(np.meshgrid(*[lo[k] + (np.arange(n[k]) + 0.5) * voxel for k in range(3)],
                                 indexing="ij"), axis=-1).reshape(-1, 3)
        centres.append(g)
    centres = np.vstack(centres)
    assert inside_mesh(centres).all()
    rng = np.random.default_rng(1)
    deep = rng.uniform(-0.5, 0.5, (4000, 3)) * (0.73, 0.41, 0.37) * (1 - 2 * voxel * 3 ** 0.5 / 0.37)
    deep = (rot.T @ deep.T).T + (0.31, -0.22, 0.5) + (1.0, 0.0, 0.0)
    covered = np.zeros(len(deep), dtype=bool)
    for c, s in boxes:
        covered |= np.all(np.abs(deep - c) <= np.divide(s, 2), axis=1)
    assert covered.all()


def test_height_and_occupancy_grids(tmp_path):
    h = np.zeros((10, 6))
    h[2:5, :] = 0.3    # a step 0.3 m high, 3 cells deep
    np.save(tmp_path / "step.npy", h)
    (box,) = map_boxes(str(tmp_path / "step.npy"), 0.1, origin=(1.0, -0.3, 0.0))
    np.testing.assert_allclose(box[0], (1.35, 0.0, 0.15), atol=1e-9)
    np.testing.assert_allclose(box[1], (0.3, 0.6, 0.3), atol=1e-9)
    occ = np.zeros((4, 4, 4), dtype=bool)
    occ[1, 1, 1] = True
    np.testing.assert_array_equal(grid_occupancy(occ, 0.1), occ)
    np.save(tmp_path / "one.npy", occ)
    (cube,) = map_boxes(str(tmp_path / "one.npy"), 0.1)
    np.testing.assert_allclose(cube[0], (0.15, 0.15, 0.15), atol=1e-9)


def _scenario(tmp_path, obstacles: str, **scenario):
    extra = "".join(f"{k} = {v}\n" for k, v in scenario.items())
    (tmp_path / "c.toml").write_text(f'extends = "paper"\n[scenario]\n{extra}\n{obstacles}')
    return load_config(str(tmp_path / "c.toml"))


def test_a_map_in_a_config_becomes_named_boxes(tmp_path):
    (tmp_path / "maps").mkdir()
    _box_mesh((1.0, -1.0, 0.0), (1.1, 1.0, 2.5)).export(str(tmp_path / "maps" / "wall.stl"))
    cfg = _scenario(tmp_path, '[[scenario.obstacles]]\ntype = "sphere"\ncenter = [0.5, 2, 0]\n'
                    'radius = 0.1\n\n[[scenario.obstacles]]\ntype = "map"\nfile = "maps/wall.stl"\n')
    sphere, wall = cfg.scenario.obstacles   # the file is relative to the config's folder
    assert sphere.type == "sphere" and wall.type == "box" and wall.name == "wall.stl box 0"
    np.testing.assert_allclose(wall.size, (0.1, 2.0, 2.5), atol=1e-9)
    # the logged config holds the boxes: it loads again without the map file
    again = cfg.to_dict()
    assert again["scenario"]["obstacles"][1]["type"] == "box"
    with pytest.raises(ConfigError, match=r"scenario\.obstacles\[1\] \(wall\.stl box 0\)"):
        _scenario(tmp_path, '[[scenario.obstacles]]\ntype = "sphere"\ncenter = [0.5, 2, 0]\n'
                  'radius = 0.1\n\n[[scenario.obstacles]]\ntype = "map"\nfile = "maps/wall.stl"\n',
                  goal="[1.05, 0.0, 0.0]")


@pytest.mark.parametrize("obstacle, message", [
    ('type = "map"\nfile = "nowhere.stl"', r"scenario\.obstacles\[0\]\.file: no such file"),
    ('type = "map"', r"missing key 'scenario\.obstacles\[0\]\.file'"),
    ('type = "map"\nfile = "c.toml"', r"scenario\.obstacles\[0\]\.file must be a mesh"),
    ('type = "box"\ncenter = [1, 1, 0]', r"missing key 'scenario\.obstacles\[0\]\.size'"),
    ('type = "box"\ncenter = [1, 1, 0]\nsize = [1, 0, 1]', r"scenario\.obstacles\[0\]\.size\[1\] must be > 0"),
    ('type = "box"\ncenter = [1, 1, 0]\nsize = [1, 1, 1]\nradius = 0.2',
     r"scenario\.obstacles\[0\]\.radius is not a key of a box"),
    ('type = "sphere"\ncenter = [1, 1, 0]', r"missing key 'scenario\.obstacles\[0\]\.radius'"),
    ('type = "sphere"\ncenter = [1, 1, 0]\nradius = 0.1\nyaw = 1.0',
     r"scenario\.obstacles\[0\]\.yaw is not a key of a sphere"),
    ('type = "cone"\ncenter = [1, 1, 0]', r"scenario\.obstacles\[0\]\.type must be one of"),
])
def test_obstacle_config_errors_name_the_index_and_key(tmp_path, obstacle, message):
    with pytest.raises(ConfigError, match=message):
        _scenario(tmp_path, f"[[scenario.obstacles]]\n{obstacle}\n")
