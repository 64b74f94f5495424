"""Occupancy grids -> GVG worlds (topo_slam.maps), the world file and plot_gvg.

The synthetic maps are drawn here (numpy -> PGM + YAML in tmp) with known topology. The
real maps are read in place from ../shared/maps (or $TOPO_SLAM_MAPS); their tests skip
when the folder is absent.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("scipy")
pytest.importorskip("skimage")
pytest.importorskip("yaml")
Image = pytest.importorskip("PIL.Image")

import topo_slam  # noqa: E402
from topo_slam import maps, simulation  # noqa: E402
from topo_slam.gvg import extract  # noqa: E402

RES = 0.05
FREE, UNKNOWN, WALL = 254, 205, 0


# --------------------------------------------------------------------------------------
# Drawing synthetic maps
# --------------------------------------------------------------------------------------


def draw(size, free_rects, obstacle_rects=(), wall=0.2, res=RES):
    """A map_server-style image: free rectangles (x0, y0, x1, y1 in metres, y up) carved
    out of unknown space, obstacle rectangles put back, walls of ``wall`` m around the
    free space."""
    from scipy import ndimage

    w, h = size
    cols, rows = int(round(w / res)), int(round(h / res))
    free = np.zeros((rows, cols), dtype=bool)

    def cells(x0, y0, x1, y1):
        return (
            slice(rows - int(round(y1 / res)), rows - int(round(y0 / res))),
            slice(int(round(x0 / res)), int(round(x1 / res))),
        )

    for r in free_rects:
        free[cells(*r)] = True
    for r in obstacle_rects:
        free[cells(*r)] = False
    img = np.full((rows, cols), UNKNOWN, dtype=np.uint8)
    img[ndimage.distance_transform_edt(~free) <= wall / res] = WALL
    img[free] = FREE
    return img


def ring_map():
    """A corridor loop (1.6 m wide) around a block, with three rooms (2.6 m square, 1 m
    doors) and a dead-end stub: 4 meet points (degree 3), 4 dead ends, one loop."""
    return draw(
        (26, 20),
        [
            (4, 4, 22, 16),
            (8.2, 0.8, 10.8, 3.4),  # room S
            (9, 3.4, 10, 4.0),
            (15.2, 16.6, 17.8, 19.2),  # room N
            (16, 16, 17, 16.6),
            (22.6, 8.7, 25.2, 11.3),  # room E
            (22, 9.5, 22.6, 10.5),
            (0.6, 9.4, 4, 10.6),  # stub W
        ],
        [(5.6, 5.6, 20.4, 14.4)],
    )


RING_JUNCTIONS = {"S": (9.5, 4.8), "N": (16.5, 15.2), "E": (21.2, 10.0), "W": (4.8, 10.0)}


def parallel_map():
    """Two parallel 1.2 m passages around a block between a west and an east corridor:
    junctions L and R joined by a parallel edge pair, two dead ends."""
    return draw(
        (30, 10),
        [
            (1, 4.4, 10, 5.6),
            (9, 6.4, 21, 7.6),
            (9, 2.4, 21, 3.6),
            (9, 2.4, 10.2, 7.6),
            (19.8, 2.4, 21, 7.6),
            (20, 4.4, 29, 5.6),
        ],
    )


def pillar_map():
    """A 6 m room with a 1.5 m pillar and one door to a dead-end corridor: one meet point
    with a self-loop around the pillar, one dead end."""
    return draw(
        (10, 11),
        [(2, 4, 8, 10), (4.5, 3.5, 5.5, 4.0), (4.4, 0.6, 5.6, 3.6)],
        [(4.25, 6.25, 5.75, 7.75)],
    )


def write_map(folder: Path, name: str, img: np.ndarray, image_name=None, **fields) -> Path:
    """Write ``img`` as ``name.pgm`` (or ``image_name``) and a map_server YAML beside it."""
    image_name = image_name or f"{name}.pgm"
    Image.fromarray(img).save(folder / image_name)
    meta = {
        "image": image_name,
        "resolution": RES,
        "origin": "[0.0, 0.0, 0.0]",
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }
    meta.update(fields)
    lines = [f"{k}: {v}" for k, v in meta.items() if v is not None]
    path = folder / f"{name}.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    folder = tmp_path_factory.mktemp("maps")
    out = {}
    for name, img in (("ring", ring_map()), ("parallel", parallel_map()), ("pillar", pillar_map())):
        path = write_map(folder, name, img)
        out[name] = (path, maps.build_gvg(path))
    return out


# --------------------------------------------------------------------------------------
# Helpers on worlds
# --------------------------------------------------------------------------------------


def oriented_polyline(gvg, x, s):
    """The polyline of the edge at slot (x, s), starting at x."""
    world = gvg.world
    e = world.edge_id(x, s)
    ex, es, _, _ = world.edges()[e]
    pl = np.asarray(gvg.polylines[e])
    return pl if (ex, es) == (x, s) else pl[::-1]


def leaving_angle(pl, dist):
    d = np.hypot(*(pl - pl[0]).T)
    far = np.flatnonzero(d >= dist)
    p = pl[far[0]] if far.size else pl[-1]
    return math.atan2(p[1] - pl[0][1], p[0] - pl[0][0]) % (2 * math.pi)


def is_cyclic_shift(seq):
    n = len(seq)
    return any(list(seq) == [(k + i) % n for i in range(n)] for k in range(n))


def vertex_near(gvg, xy, tol=0.6):
    d = np.hypot(*(gvg.positions - np.asarray(xy)).T)
    v = int(np.argmin(d))
    assert d[v] < tol, f"no vertex within {tol} m of {xy} (nearest {d[v]:.2f} m)"
    return v


def check_consistent(gvg):
    """Planar, connected, positions/polylines consistent with the world."""
    world = gvg.world
    assert world.is_planar() and world.is_connected()
    assert topo_slam.is_planar(world.rotation) and topo_slam.genus(world.rotation) == 0
    assert gvg.positions.shape == (world.num_vertices, 2)
    assert len(gvg.polylines) == world.num_edges
    for e, (x, _, w, _) in enumerate(world.edges()):
        pl = gvg.polylines[e]
        assert np.allclose(pl[0], gvg.positions[x]) and np.allclose(pl[-1], gvg.positions[w])
        # The feature is the length (smoothed): close to the polyline's own length.
        length = np.hypot(*np.diff(pl, axis=0).T).sum()
        assert world.edge_features[e, 0] == pytest.approx(length, rel=0.1, abs=0.2)
    assert np.all(world.vertex_features > 0)


# --------------------------------------------------------------------------------------
# Synthetic maps: exact topology
# --------------------------------------------------------------------------------------


def test_ring_topology(synthetic):
    _, gvg = synthetic["ring"]
    st = gvg.stats()
    assert (st["vertices"], st["edges"], st["loops"]) == (8, 8, 1)
    assert st["degrees"] == {1: 4, 3: 4}
    assert (st["parallel_edges"], st["self_loops"]) == (0, 0)
    assert gvg.repaired == ()
    check_consistent(gvg)
    world = gvg.world
    # Every meet point where it was drawn, with its dead end on the outside.
    for _, xy in RING_JUNCTIONS.items():
        v = vertex_near(gvg, xy)
        assert world.degree(v) == 3
        dead = [w for (w, _) in world.rotation[v] if world.degree(w) == 1]
        assert len(dead) == 1
    # Clearance: half the corridor width, about 0.8 m, at the meet points.
    meet = world.degrees() == 3
    assert np.allclose(world.vertex_features[meet, 0], 0.8, atol=0.1)


def test_ring_orders_are_counter_clockwise(synthetic):
    _, gvg = synthetic["ring"]
    world = gvg.world
    # At the south T-junction the corridor goes east (0 deg), west (180) and the room is
    # south (270): counter-clockwise from east that is east, west, south.
    v = vertex_near(gvg, RING_JUNCTIONS["S"])
    kinds = []
    for s in range(3):
        pl = oriented_polyline(gvg, v, s)
        a = math.degrees(leaving_angle(pl, 1.0))
        kinds.append("east" if a < 45 or a > 315 else "west" if 135 < a < 225 else "south")
    assert kinds == ["east", "west", "south"]
    # Every vertex: slots in increasing angle of departure (slot 0 closest to east).
    for x in range(world.num_vertices):
        angles = [leaving_angle(oriented_polyline(gvg, x, s), 0.6) for s in range(world.degree(x))]
        assert is_cyclic_shift(np.argsort(angles)), (x, angles)


def test_parallel_edge_pair(synthetic):
    _, gvg = synthetic["parallel"]
    st = gvg.stats()
    assert (st["vertices"], st["edges"], st["loops"]) == (4, 4, 1)
    assert st["degrees"] == {1: 2, 3: 2}
    assert (st["parallel_edges"], st["self_loops"]) == (1, 0)
    check_consistent(gvg)
    world = gvg.world
    left = vertex_near(gvg, (9.6, 5.0))
    right = vertex_near(gvg, (20.4, 5.0))
    assert world.degree(left) == world.degree(right) == 3

    def kinds(v):
        out = []
        for s in range(3):
            w, _ = world.rotation[v][s]
            if world.degree(w) == 1:
                out.append("end")
            else:
                assert w == (right if v == left else left)
                pl = oriented_polyline(gvg, v, s)
                out.append("upper" if pl[:, 1].mean() > 5.0 else "lower")
        return out

    # The two parallel edges end at the same vertex: only their polylines tell them apart.
    # Counter-clockwise at L: upper (north), the corridor west, lower (south); at R: the
    # corridor east first, then upper, then lower.
    assert kinds(left) == ["upper", "end", "lower"]
    assert kinds(right) == ["end", "upper", "lower"]


def test_pillar_self_loop(synthetic):
    _, gvg = synthetic["pillar"]
    st = gvg.stats()
    assert (st["vertices"], st["edges"], st["loops"]) == (2, 2, 1)
    assert st["degrees"] == {1: 1, 3: 1}
    assert st["self_loops"] == 1
    check_consistent(gvg)
    world = gvg.world
    j = vertex_near(gvg, (5.0, 5.1))
    loop = [e for e, (x, _, w, _) in enumerate(world.edges()) if x == w]
    assert len(loop) == 1
    x, s, _, t = world.edges()[loop[0]]
    assert x == j
    pl = gvg.polylines[loop[0]]
    # The loop goes round the pillar: about the ring midway between pillar and walls.
    assert pl[:, 0].min() < 4.0 < 6.0 < pl[:, 0].max() and pl[:, 1].max() > 8.0
    # Orientation: leaving by slot s, the loop runs counter-clockwise (positive area)
    # iff its other end t follows s counter-clockwise; the door corridor comes next.
    area = 0.5 * np.sum(pl[:-1, 0] * pl[1:, 1] - pl[1:, 0] * pl[:-1, 1])
    first, second = (s, t) if area > 0 else (t, s)
    assert (first + 1) % 3 == second
    door = 3 - s - t
    assert (second + 1) % 3 == door
    assert world.degree(world.rotation[j][door][0]) == 1


def test_rotated_maps_keep_their_topology(tmp_path):
    from scipy import ndimage

    for angle in (17, 30):
        for name, img, want in (
            ("ring", ring_map(), {1: 4, 3: 4}),
            ("parallel", parallel_map(), {1: 2, 3: 2}),
        ):
            rot = ndimage.rotate(img, angle, order=0, cval=UNKNOWN, reshape=True)
            gvg = maps.build_gvg(write_map(tmp_path, f"{name}{angle}", rot))
            assert gvg.stats()["degrees"] == want and gvg.stats()["loops"] == 1
            check_consistent(gvg)


def test_a_pure_ring_is_one_vertex_with_a_self_loop(tmp_path):
    img = draw((12, 10), [(1, 1, 11, 9)], [(2.4, 2.4, 9.6, 7.6)])
    gvg = maps.build_gvg(write_map(tmp_path, "annulus", img))
    assert gvg.world.rotation == (((0, 1), (0, 0)),)
    check_consistent(gvg)


def test_cleaning_specks_slivers_and_narrow_gaps(tmp_path):
    img = ring_map()
    rows, _ = img.shape

    def cell(x, y):
        return rows - int(round(y / RES)), int(round(x / RES))

    # Specks in the corridor (obstacle pixels): filled, no extra loop.
    for x, y in ((7.0, 4.8), (13.0, 15.0), (21.0, 12.0)):
        r, c = cell(x, y)
        img[r : r + 3, c : c + 3] = WALL
    # A laser-ray sliver leaking from the corridor into the block (2 px wide, 5 m long).
    r, c = cell(12.0, 5.6)
    img[r : r + 100, c : c + 2] = FREE
    # A gap narrower than the robot through the outer wall into unknown space, with a
    # free pocket behind it.
    r0, c0 = cell(4.0, 12.5)
    img[r0 : r0 + 4, c0 - 4 : c0 + 2] = FREE
    img[r0 - 20 : r0 + 24, c0 - 64 : c0 - 4] = FREE
    gvg = maps.build_gvg(write_map(tmp_path, "noisy", img))
    st = gvg.stats()
    assert (st["vertices"], st["edges"], st["loops"]) == (8, 8, 1)
    assert st["degrees"] == {1: 4, 3: 4}
    # Without cleaning the specks make loops.
    raw = maps.build_gvg(write_map(tmp_path, "noisy2", img), speck_area=0.0)
    assert raw.stats()["loops"] > 1


def test_parameters_change_the_graph(tmp_path):
    path = write_map(tmp_path, "ring", ring_map())
    # No opening and no spur removal: some corner branches of the raw skeleton stay.
    full = maps.build_gvg(path, robot_radius=0.0, min_spur=0.0)
    assert full.stats()["vertices"] > 8 and full.stats()["loops"] == 1
    check_consistent(full)
    # A robot too wide for the doors (1 m) loses the rooms.
    wide = maps.build_gvg(path, robot_radius=0.55)
    assert wide.stats()["degrees"] == {1: 1, 3: 1} and wide.stats()["loops"] == 1
    with pytest.raises(ValueError, match="robot_radius"):
        maps.build_gvg(path, robot_radius=-1.0)
    with pytest.raises(ValueError, match="wider than the robot"):
        maps.build_gvg(path, robot_radius=3.0)


def test_merge_distance_joins_close_junctions(tmp_path):
    # A crossing of two 1.6 m corridors: one meet point of degree 4, or two of degree 3
    # joined by a tiny edge; merging makes it one in either case.
    img = draw((20, 20), [(1, 9.2, 19, 10.8), (9.2, 1, 10.8, 19)])
    path = write_map(tmp_path, "cross", img)
    merged = maps.build_gvg(path, merge_distance=0.5)
    assert merged.stats()["degrees"] == {1: 4, 4: 1}
    check_consistent(merged)


def test_origin_and_yaw_place_the_map(tmp_path):
    img = pillar_map()
    base = maps.build_gvg(write_map(tmp_path, "a", img))
    moved = maps.build_gvg(write_map(tmp_path, "b", img, origin="[2.0, -3.0, 0.5]"))
    assert moved.world == base.world
    c, s = math.cos(0.5), math.sin(0.5)
    expect = base.positions @ np.array([[c, s], [-s, c]]) + [2.0, -3.0]
    assert np.allclose(moved.positions, expect)


# --------------------------------------------------------------------------------------
# Order repair and the planarity guard
# --------------------------------------------------------------------------------------


def test_disagreeing_directions_are_repaired_not_trusted():
    # A star drawn by hand: centre pixel 0 with arms east, north, south; its rotation
    # deliberately lists them east, south, north (clockwise), as a noisy junction would
    # if the directions near it were wrong. The skeleton's rotation is kept, the vertex
    # is reported, and the world is still planar.
    coords = np.array([[10, 10]] + [[10, 10 + k] for k in range(1, 9)])
    coords = np.concatenate(
        [coords, [[10 - k, 10] for k in range(1, 9)], [[10 + k, 10] for k in range(1, 9)]]
    )
    g = extract._Graph(coords, np.full(len(coords), 3.0))
    east, north, south = list(range(0, 9)), [0] + list(range(9, 17)), [0] + list(range(17, 25))
    g.path = {0: east, 1: north, 2: south}
    for v, hs in ((0, [0, 4, 2]), (8, [1]), (16, [3]), (24, [5])):
        g.pix[v], g.rot[v] = v, hs
        for h in hs:
            g.hv[h] = v
    world, positions, _, repaired, geo_planar = extract._to_world(g, 30, 1.0, (0.0, 0.0, 0.0))
    assert repaired == (0,) and geo_planar
    # Vertex 0 is the centre; slot 0 east, then the kept order: south, north.
    ends = [positions[w] - positions[0] for (w, _) in world.rotation[0]]
    assert [np.sign(np.round(d)).tolist() for d in ends] == [[1, 0], [0, -1], [0, 1]]
    assert world.is_planar()


def test_a_non_planar_result_raises(tmp_path, monkeypatch):
    path = write_map(tmp_path, "ring", ring_map())
    torus = simulation.World((((0, 2), (0, 3), (0, 0), (0, 1)),), np.ones((2, 1)), np.ones((1, 1)))
    assert not torus.is_planar()

    def fake(*args, **kwargs):
        return torus, np.zeros((1, 2)), (np.zeros((2, 2)),) * 2, (), False

    monkeypatch.setattr(extract, "_to_world", fake)
    with pytest.raises(ValueError, match="planar"):
        maps.build_gvg(path)


# --------------------------------------------------------------------------------------
# Reading maps: map_server rules
# --------------------------------------------------------------------------------------

VALUES = np.array([[0, 26, 50, 100, 128, 150, 200, 205, 206, 230, 250, 254, 255]], np.uint8)


def test_trinary_thresholds(tmp_path):
    grid = maps.read_map_yaml(write_map(tmp_path, "v", VALUES))
    assert grid.occupancy.tolist() == [[100, 100, 100, -1, -1, -1, -1, -1, 0, 0, 0, 0, 0]]
    assert grid.free.tolist() == [[v >= 206 for v in VALUES[0]]]
    assert grid.resolution == RES and grid.origin == (0.0, 0.0, 0.0)
    assert grid.source["mode"] == "trinary"
    # Thresholds from the file.
    grid = maps.read_map_yaml(
        write_map(tmp_path, "v2", VALUES, occupied_thresh=0.9, free_thresh=0.5)
    )
    assert grid.occupancy.tolist() == [[100, -1, -1, -1, 0, 0, 0, 0, 0, 0, 0, 0, 0]]


def test_negate(tmp_path):
    grid = maps.read_map_yaml(write_map(tmp_path, "v", VALUES, negate=1))
    # v -> 255 - v: 0, 26 free; 50 -> p = 50/255 > 0.196 unknown; 200 and up occupied.
    assert grid.occupancy.tolist() == [[0, 0, -1, -1, -1, -1, 100, 100, 100, 100, 100, 100, 100]]
    grid = maps.read_map_yaml(write_map(tmp_path, "v2", VALUES, negate="true"))
    assert grid.occupancy[0, 0] == 0


def test_scale_mode(tmp_path):
    grid = maps.read_map_yaml(write_map(tmp_path, "v", VALUES, mode="scale"))
    occ = grid.occupancy[0]
    assert occ[:3].tolist() == [100, 100, 100] and occ[8:].tolist() == [0] * 5
    mid = occ[3:8]
    assert np.all((mid >= 1) & (mid <= 99)) and np.all(np.diff(mid) < 0)
    # 128: p = 127/255, ratio (p - 0.196) / (0.65 - 0.196), value 1 + 98 ratio = 66.
    assert occ[4] == 66
    assert grid.free.tolist() == [[v >= 206 for v in VALUES[0]]]


def test_scale_mode_transparency_and_colour(tmp_path):
    # RGBA: a free-white pixel that is transparent is unknown in scale mode, free in
    # trinary; colour channels are averaged without alpha.
    rgba = np.zeros((1, 4, 4), np.uint8)
    rgba[0, 0] = (254, 254, 254, 255)
    rgba[0, 1] = (254, 254, 254, 0)
    rgba[0, 2] = (255, 0, 255, 255)  # mean 170: p = 1/3, unknown in trinary
    rgba[0, 3] = (0, 0, 0, 255)
    Image.fromarray(rgba, "RGBA").save(tmp_path / "c.png")
    scale = maps.read_map_yaml(write_map(tmp_path, "s", rgba, image_name="c.png", mode="scale"))
    assert scale.occupancy[0].tolist()[:2] == [0, -1] and scale.occupancy[0, 3] == 100
    assert 1 <= scale.occupancy[0, 2] <= 99
    tri = maps.read_map_yaml(write_map(tmp_path, "t", rgba, image_name="c.png"))
    assert tri.occupancy[0].tolist() == [0, 0, -1, 100]


def test_raw_mode(tmp_path):
    img = np.array([[0, 10, 50, 100, 101, 255]], np.uint8)
    grid = maps.read_map_yaml(write_map(tmp_path, "r", img, mode="raw"))
    assert grid.occupancy.tolist() == [[0, 10, 50, 100, -1, -1]]
    assert grid.free.tolist() == [[True, True, False, False, False, False]]


def test_plain_images(tmp_path):
    img = ring_map()
    Image.fromarray(img).save(tmp_path / "ring.png")
    with pytest.raises(ValueError, match="resolution"):
        maps.load_map(tmp_path / "ring.png")
    grid = maps.load_map(tmp_path / "ring.png", resolution=RES)
    assert grid.source["yaml"] is None and grid.shape == img.shape
    gvg = maps.extract_gvg(grid)
    assert gvg.stats()["degrees"] == {1: 4, 3: 4}
    # 16-bit grey images are scaled to 8 bits.
    Image.fromarray(img.astype(np.uint16) * 257).save(tmp_path / "ring16.png")
    grid16 = maps.read_image(tmp_path / "ring16.png", RES)
    assert np.array_equal(grid16.free, grid.free)
    with pytest.raises(ValueError, match="YAML"):
        maps.load_map(write_map(tmp_path, "r", img), resolution=0.1)


def test_yaml_paths_and_errors(tmp_path):
    img = VALUES
    sub = tmp_path / "sub"
    sub.mkdir()
    Image.fromarray(img).save(sub / "m.pgm")
    # Relative to the YAML's folder, or absolute.
    (tmp_path / "rel.yaml").write_text("image: sub/m.pgm\nresolution: 0.1\norigin: [1, 2, 0]\n")
    grid = maps.read_map_yaml(tmp_path / "rel.yaml")
    assert grid.origin == (1.0, 2.0, 0.0) and grid.resolution == 0.1
    (tmp_path / "abs.yaml").write_text(
        f"image: {sub / 'm.pgm'}\nresolution: 0.1\norigin: [0, 0, 0]\n"
    )
    assert maps.read_map_yaml(tmp_path / "abs.yaml").shape == img.shape

    def bad(text, match, exc=ValueError):
        p = tmp_path / "bad.yaml"
        p.write_text(text)
        with pytest.raises(exc, match=match):
            maps.read_map_yaml(p)

    ok = "image: sub/m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n"
    bad("resolution: 0.1\norigin: [0, 0, 0]\n", "'image'")
    bad("image: sub/m.pgm\norigin: [0, 0, 0]\n", "'resolution'")
    bad("image: sub/m.pgm\nresolution: 0.1\n", "'origin'")
    bad(ok.replace("0.1", "-0.1"), "resolution must be > 0")
    bad(ok.replace("0.1", "abc"), "resolution must be a number")
    bad(ok.replace("[0, 0, 0]", "[0]"), "origin")
    bad(ok + "mode: fancy\n", "mode must be one of")
    bad(ok + "negate: 2\n", "negate")
    bad(ok + "free_thresh: 0.7\noccupied_thresh: 0.6\n", "free_thresh < occupied_thresh")
    bad("image: [unclosed\n", "not valid YAML")
    bad("- a list\n", "mapping")
    bad(ok.replace("sub/m.pgm", "missing.pgm"), "not found", FileNotFoundError)
    (tmp_path / "junk.pgm").write_bytes(b"not an image")
    bad(ok.replace("sub/m.pgm", "junk.pgm"), "not a readable image")


# --------------------------------------------------------------------------------------
# World file
# --------------------------------------------------------------------------------------


def test_world_file_round_trip(synthetic, tmp_path):
    for name in ("ring", "parallel", "pillar"):
        _, gvg = synthetic[name]
        path = maps.save_world(tmp_path / f"{name}.world.json", gvg)
        back = maps.load_world(path)
        assert back.world == gvg.world
        assert np.array_equal(back.world.edge_features, gvg.world.edge_features)
        assert np.allclose(back.positions, gvg.positions, atol=1e-6)
        assert len(back.polylines) == len(gvg.polylines)
        for a, b in zip(back.polylines, gvg.polylines):
            assert np.allclose(a, b, atol=1e-6)
        assert np.array_equal(back.free, gvg.free)
        assert np.array_equal(back.occupancy, gvg.occupancy)
        assert back.resolution == gvg.resolution and back.origin == gvg.origin
        assert back.parameters == gvg.parameters and back.repaired == gvg.repaired
        assert back.source["image_sha256"] == gvg.source["image_sha256"]
        assert back.stats() == gvg.stats()
        doc = json.loads(path.read_text())
        assert doc["format"] == "topo_slam-world" and doc["version"] == 1
        assert doc["feature_names"] == {"edge": ["length_m"], "vertex": ["clearance_m"]}
    # Without the grid; and a bare World.
    _, gvg = synthetic["ring"]
    slim = maps.load_world(maps.save_world(tmp_path / "slim.json", gvg, include_grid=False))
    assert slim.free is None and slim.occupancy is None and slim.resolution == RES
    world = simulation.default_world()
    bare = maps.load_world(maps.save_world(tmp_path / "bare.json", world))
    assert bare.world == world and bare.positions is None and bare.polylines is None


def test_world_file_errors(synthetic, tmp_path):
    _, gvg = synthetic["pillar"]
    good = json.loads(maps.save_world(tmp_path / "good.json", gvg).read_text())
    path = tmp_path / "bad.json"

    def bad(doc, match):
        path.write_text(doc if isinstance(doc, str) else json.dumps(doc))
        with pytest.raises(ValueError, match=match):
            maps.load_world(path)

    def edit(**changes):
        doc = json.loads(json.dumps(good))
        for k, v in changes.items():
            if v is KeyError:
                del doc[k]
            else:
                doc[k] = v
        return doc

    bad("{not json", "not valid JSON")
    bad("[1, 2]", "not a topo_slam world file")
    bad(edit(format="other"), "not a topo_slam world file")
    bad(edit(version=2), "newer")
    bad(edit(version="1"), "version must be a positive integer")
    bad(edit(version=KeyError), "missing key 'version'")
    bad(edit(rotation=KeyError), "missing key 'rotation'")
    bad(edit(rotation=[[[0, 1], [0, 0], [1, 0]], [[0, 1]]]), "involutive")
    bad(edit(rotation=[[[0, 1], [0, 0], [1, 0]], []]), "degree 0")
    bad(edit(edge_features=[[1.0]]), "edge_features")
    bad(edit(vertex_features=[[1.0], ["x"]]), "vertex_features")
    bad(edit(num_edges=3), "num_edges")
    bad(edit(positions=[[0.0, 0.0]]), "positions has 1 rows")
    bad(edit(polylines=good["polylines"][:1]), "polylines must be a list of 2")
    bad(edit(polylines=[good["polylines"][0], [[9.0, 9.0], [8.0, 8.0]]]), "must run from")
    doc = edit()
    doc["map"]["free"] = "!!!"
    bad(doc, "map.free")
    doc = edit()
    doc["map"]["height"] += 1
    bad(doc, "map.free")
    doc = edit()
    doc["vertex_features"][0][0] = float("nan")
    path.write_text(json.dumps(doc))  # writes NaN, which json.loads accepts
    with pytest.raises(ValueError, match="non-finite"):
        maps.load_world(path)
    # Unknown keys are ignored.
    path.write_text(json.dumps(edit(future_key={"a": 1})))
    assert maps.load_world(path).world == gvg.world
    with pytest.raises(TypeError):
        maps.save_world(tmp_path / "x.json", "not a world")


# --------------------------------------------------------------------------------------
# Command line and figure
# --------------------------------------------------------------------------------------


def run_cli(argv):
    parser = argparse.ArgumentParser(prog="topo-slam")
    maps.add_cli(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.run(args)


def test_cli_gvg(tmp_path, capsys):
    path = write_map(tmp_path, "ring", ring_map())
    out = tmp_path / "out"
    assert run_cli(["gvg", str(path), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "8 vertices, 8 edges, 1 loops" in text and "degrees: 1:4 3:4" in text
    gvg = maps.load_world(out / "ring.world.json")
    assert gvg.stats()["degrees"] == {1: 4, 3: 4}
    assert (out / "ring.gvg.png").stat().st_size > 1000
    # Options, no figure, plain image.
    Image.fromarray(pillar_map()).save(tmp_path / "pillar.png")
    out2 = tmp_path / "out2"
    argv = ["gvg", str(tmp_path / "pillar.png"), "--out", str(out2), "--no-figure"]
    assert run_cli(argv + ["--resolution", "0.05", "--min-spur", "1.5"]) == 0
    assert maps.load_world(out2 / "pillar.world.json").parameters["min_spur"] == 1.5
    assert not (out2 / "pillar.gvg.png").exists()
    # Errors: exit 1 with a message.
    assert run_cli(["gvg", str(tmp_path / "pillar.png"), "--out", str(out2)]) == 1
    assert "resolution" in capsys.readouterr().err
    assert run_cli(["gvg", str(tmp_path / "nope.yaml"), "--out", str(out2)]) == 1
    with pytest.raises(SystemExit):
        run_cli(["gvg", str(path), "--out", str(out), "--robot-radius", "-1"])


def test_plot_gvg_with_hypotheses(synthetic, tmp_path):
    pytest.importorskip("matplotlib")
    from topo_slam.plots import plot_gvg

    _, gvg = synthetic["ring"]
    world = gvg.world
    walk = simulation.random_walk(
        world, 40, np.random.default_rng(1), edge_sd=0.05, vertex_sd=0.02, policy="no_reversal"
    )
    slam = topo_slam.TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=0.05**2,
        vertex_noise=0.02**2,
    )
    slam.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    truth = simulation.true_hypothesis(world, walk)
    best = slam.best()
    wv, _ = maps.hypothesis_correspondence(best, walk)
    if best.key() == truth.key():
        assert wv == truth.world_vertex
    ax = plot_gvg(gvg, labels=True)
    ax = plot_gvg(gvg, hypothesis=best, walk=walk)
    ax.figure.savefig(tmp_path / "best.png")
    ax = plot_gvg(gvg, hypothesis=truth)  # TrueHypothesis carries world_vertex
    assert (tmp_path / "best.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="world_vertex"):
        plot_gvg(gvg, hypothesis=best)
    # The correspondence of the true hypothesis is exact, for every leaf it is computed.
    for h in slam.hypotheses():
        hv, _ = maps.hypothesis_correspondence(h, walk)
        assert len(hv) == h.num_vertices


# --------------------------------------------------------------------------------------
# Real maps (../shared/maps; skipped when absent)
# --------------------------------------------------------------------------------------


def real_maps_dir() -> Path:
    env = os.environ.get("TOPO_SLAM_MAPS")
    if env:
        return Path(env)
    return Path(__file__).resolve().parent.parent.parent / "shared" / "maps"


REAL = {
    # name: (vertex range, loop range)
    "intel": ((70, 120), (6, 16)),
    "willow-full": ((140, 220), (16, 32)),
}


@pytest.fixture(scope="module")
def real_gvg():
    cache = {}

    def get(name):
        path = real_maps_dir() / f"{name}.yaml"
        if not path.is_file():
            pytest.skip(f"real map {path} not found (set TOPO_SLAM_MAPS to the maps folder)")
        if name not in cache:
            cache[name] = maps.build_gvg(path)
        return cache[name]

    return get


@pytest.mark.parametrize("name", sorted(REAL))
def test_real_map_sizes(real_gvg, name):
    gvg = real_gvg(name)
    (vlo, vhi), (llo, lhi) = REAL[name]
    st = gvg.stats()
    assert vlo <= st["vertices"] <= vhi, st
    assert llo <= st["loops"] <= lhi, st
    assert st["components"] == 1 and st["planar"]
    check_consistent(gvg)
    ones_and_threes = st["degrees"].get(1, 0) + st["degrees"].get(3, 0)
    assert ones_and_threes >= 0.95 * st["vertices"], st["degrees"]
    assert min(st["degrees"]) >= 1 and max(st["degrees"]) <= 5
    # Clearances and lengths are plausible for a building (m).
    assert 0.3 < st["mean_clearance"] < 2.0 and 1.0 < st["mean_length"] < 8.0


@pytest.mark.parametrize("name", sorted(REAL))
def test_real_map_walk_keeps_the_truth(real_gvg, name):
    gvg = real_gvg(name)
    world = gvg.world
    edge_sd = 0.03 * gvg.stats()["mean_length"]
    walk = simulation.random_walk(
        world, 60, np.random.default_rng(7), edge_sd=edge_sd, vertex_sd=0.03, policy="no_reversal"
    )
    slam = topo_slam.TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=edge_sd**2,
        vertex_noise=0.03**2,
        gate=None,
        posterior_threshold=1e-6,
    )
    reports = slam.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    key = simulation.true_hypothesis(world, walk).key()
    keys = [h.key() for h in slam.hypotheses()]
    # With the gate off only the posterior threshold can drop the truth; the best leaf
    # need not be the truth (perceptual aliasing), which the bench reports.
    assert key in keys, f"truth lost; peak leaves {max(r.leaves for r in reports)}"


# --------------------------------------------------------------------------------------
# Wrong turns: the path of a hypothesis through its map
# --------------------------------------------------------------------------------------

from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


def replay_check(hyp, walk, offsets):
    """Replay ``offsets`` on ``hyp``'s map, independently of the search: the path meets
    edges and vertices in their order, ends in the state and gives the counts and means."""
    edge_of = {}
    for e, (x, s, w, t) in enumerate(hyp.edges):
        edge_of[x, s] = edge_of[w, t] = e
    v, a = 0, 0
    met_edges, met_vertices = [], [0]
    ze: dict[int, list] = {}
    zv: dict[int, list] = {0: [walk.initial_vertex_measurement]}
    for i, d in enumerate(offsets):
        beta = (a + int(walk.us[i]) + int(d)) % len(hyp.slots[v])
        e = edge_of[v, beta]
        if e not in met_edges:
            met_edges.append(e)
        v, a = hyp.slots[v][beta]
        if v not in met_vertices:
            met_vertices.append(v)
        ze.setdefault(e, []).append(walk.edge_measurements[i])
        zv.setdefault(v, []).append(walk.vertex_measurements[i])
    assert (v, a) == (hyp.vertex, hyp.arrival_edge)
    assert met_edges == list(range(hyp.num_edges))
    assert met_vertices == list(range(hyp.num_vertices))
    assert [len(ze[e]) for e in range(hyp.num_edges)] == list(hyp.edge_counts)
    assert [len(zv[x]) for x in range(hyp.num_vertices)] == list(hyp.vertex_counts)
    for e in range(hyp.num_edges):
        assert np.allclose(np.mean(ze[e], axis=0), hyp.edge_means[e], rtol=1e-9, atol=1e-12)
    for x in range(hyp.num_vertices):
        assert np.allclose(np.mean(zv[x], axis=0), hyp.vertex_means[x], rtol=1e-9, atol=1e-12)


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 7),
    k=st.integers(0, 25),
    p_slip=st.sampled_from([0.3, 0.6, 0.95]),
)
def test_the_path_of_a_slipping_truth(seed, n, k, p_slip):
    rng = np.random.default_rng(seed)
    world = simulation.random_planar_world(rng, n, edge_values=[1.0, 2.0, 3.0])
    walk = simulation.random_walk(world, 25, rng, p_slip=p_slip)
    truth = simulation.true_hypothesis(world, walk, k)
    offsets = maps.hypothesis_slips(truth, walk, k)
    assert offsets.dtype == np.int64 and offsets.tolist() == walk.slips[:k].tolist()
    replay_check(truth, walk, offsets)
    if k == len(walk):
        world_vertex, slot_offset = maps.hypothesis_correspondence(truth, walk)
        assert world_vertex == truth.world_vertex
        # Hypothesis slot j of x is world slot (s_x + j) mod deg, s_x the slot x was
        # first entered by (the start: the start slot).
        tv = walk.true_vertices.tolist()
        assert slot_offset == tuple(int(walk.true_slots[tv.index(v)]) for v in world_vertex)


def test_the_paths_of_the_leaves_of_a_slipping_tracker():
    world = simulation.default_world()
    walk = simulation.random_walk(
        world, 60, np.random.default_rng(0), policy="no_reversal", p_slip=0.15
    )
    truth = simulation.true_hypothesis(world, walk)
    slam = topo_slam.TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=0.01,
        vertex_noise=0.01,
        p_slip=0.15,
    )
    slam.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    leaves = slam.hypotheses()
    assert truth.key() in [h.key() for h in leaves] and len(leaves) > 5
    other_turns = 0
    for h in leaves:
        offsets = maps.hypothesis_slips(h, walk)
        replay_check(h, walk, offsets)
        world_vertex, _ = maps.hypothesis_correspondence(h, walk)
        if h.key() == truth.key():
            assert offsets.tolist() == walk.slips.tolist()
            assert world_vertex == truth.world_vertex
        other_turns += offsets.tolist() != walk.slips.tolist()
    assert other_turns > 5  # leaves that took other turns than the robot did
    # A leaf that took other turns than the robot, early (step 2) and late: found at once
    # among the paths the degree test allows.
    walk = simulation.random_walk(
        world, 120, np.random.default_rng(1), policy="no_reversal", p_slip=0.2
    )
    slam = topo_slam.TopoSlam(
        walk.initial_degree,
        walk.initial_vertex_measurement,
        edge_noise=0.01,
        vertex_noise=0.01,
        p_slip=0.2,
        max_hypotheses=300,
        on_limit="keep_best",
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the max_hypotheses cut
        slam.run(walk.us, walk.degrees, walk.edge_measurements, walk.vertex_measurements)
    best = slam.best()
    offsets = maps.hypothesis_slips(best, walk)
    replay_check(best, walk, offsets)
    assert offsets[1] != walk.slips[1] and np.count_nonzero(offsets != walk.slips) > 3
    # A tracker that models wrong turns, on a walk without them.
    plain = simulation.random_walk(world, 40, np.random.default_rng(1), policy="no_reversal")
    slam = topo_slam.TopoSlam(
        plain.initial_degree,
        plain.initial_vertex_measurement,
        edge_noise=0.01,
        vertex_noise=0.01,
        p_slip=0.15,
    )
    slam.run(plain.us, plain.degrees, plain.edge_measurements, plain.vertex_measurements)
    for h in slam.hypotheses(top=30):
        replay_check(h, plain, maps.hypothesis_slips(h, plain))
    # A tracker without wrong turns: every leaf's path is the one without them.
    slam = topo_slam.TopoSlam(
        plain.initial_degree, plain.initial_vertex_measurement, edge_noise=0.01, vertex_noise=0.01
    )
    slam.run(plain.us, plain.degrees, plain.edge_measurements, plain.vertex_measurements)
    for h in slam.hypotheses():
        assert maps.hypothesis_slips(h, plain).tolist() == [0] * len(plain)
    # A map that does not explain the walk.
    with pytest.raises(ValueError, match="does not explain"):
        maps.hypothesis_slips(slam.best(), walk)
    with pytest.raises(ValueError, match="steps must be in 0..40"):
        maps.hypothesis_slips(slam.best(), plain, 41)
