"""Maps in map_server's format: what nav2 loads is what we load, what map_saver writes is what we write, and
every bad file is one line of MapError; free space, placement and free-space distances on the grid."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

from tdec_sim.core.maps import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    FreeSpace,
    MapError,
    OccupancyMap,
    load_map,
    merge_runs,
    random_map,
    save_map,
)

# One row of grey pixels, and what nav2_map_server makes of each with occupied_thresh 0.65, free_thresh 0.196
PIXELS = [0, 50, 128, 205, 230, 254, 255]
EXPECTED = {
    ("trinary", 0): [OCCUPIED, OCCUPIED, UNKNOWN, UNKNOWN, FREE, FREE, FREE],  # occ = 1 - p/255; 205 -> 0.19608
    ("trinary", 1): [FREE, UNKNOWN, UNKNOWN, OCCUPIED, OCCUPIED, OCCUPIED, OCCUPIED],  # negate: occ = p/255
    ("scale", 0): [OCCUPIED, OCCUPIED, 67, 0, FREE, FREE, FREE],  # rint((0.498 - 0.196) / 0.454 * 100) = 67
    ("raw", 0): [0, 50, UNKNOWN, UNKNOWN, UNKNOWN, UNKNOWN, UNKNOWN],  # the pixel value itself when <= 100
}


def write_map(folder: Path, image: Image.Image, mode: str = "trinary", negate: int = 0, name: str = "m") -> Path:
    """A map_server YAML beside ``image`` (saved as PGM, or PNG when it has alpha)."""
    suffix = ".png" if image.mode in ("LA", "RGBA") else ".pgm"
    image.save(folder / f"{name}{suffix}")
    yaml_path = folder / f"{name}.yaml"
    yaml_path.write_text(f"image: {name}{suffix}\nmode: {mode}\nresolution: 0.05\norigin: [-1.5, 2.0, 0.0]\n"
                         f"negate: {negate}\noccupied_thresh: 0.65\nfree_thresh: 0.196\n")
    return yaml_path


def test_a_grid_drawn_by_hand_survives_save_and_load_exactly(tmp_path: Path) -> None:
    cells = np.zeros((4, 6), np.int8)
    cells[0, :] = OCCUPIED  # the bottom row (smallest y)
    cells[2, 1:4] = UNKNOWN
    cells[3, 5] = OCCUPIED  # top right
    drawn = OccupancyMap(cells, 0.05, (-1.025, 3.5, 0.0))
    image = save_map(drawn, tmp_path / "hand.yaml")
    loaded = load_map(tmp_path / "hand.yaml")
    np.testing.assert_array_equal(loaded.cells, cells)
    assert loaded.resolution == 0.05 and loaded.origin == (-1.025, 3.5, 0.0)
    pixels = np.asarray(Image.open(image))
    assert pixels[0, 5] == 0 and pixels[-1, 0] == 0  # image row 0 is the top of the map
    assert set(np.unique(pixels)) == {0, 205, 254}  # map_saver's trinary values
    text = (tmp_path / "hand.yaml").read_text()
    assert "mode: trinary" in text and "free_thresh: 0.196" in text and "image: hand.pgm" in text


@pytest.mark.parametrize(("mode", "negate"), list(EXPECTED))
def test_each_mode_reads_pixels_as_nav2_map_server_does(tmp_path: Path, mode: str, negate: int) -> None:
    image = Image.fromarray(np.array([PIXELS, PIXELS[::-1]], np.uint8), mode="L")
    loaded = load_map(write_map(tmp_path, image, mode, negate))
    np.testing.assert_array_equal(loaded.cells[1], EXPECTED[(mode, negate)])  # image row 0 is the map's top
    np.testing.assert_array_equal(loaded.cells[0], EXPECTED[(mode, negate)][::-1])


def test_alpha_is_averaged_in_trinary_mode_and_unknown_in_scale_mode(tmp_path: Path) -> None:
    grey_alpha = np.array([[[254, 255], [254, 0], [0, 255]]], np.uint8)  # free opaque, free transparent, wall
    image = Image.fromarray(grey_alpha, mode="LA")
    trinary = load_map(write_map(tmp_path, image, "trinary", name="t"))
    scale = load_map(write_map(tmp_path, image, "scale", name="s"))
    # trinary: (3 * 254 + 0) / 4 = 190.5 of 255 -> occ 0.253: unknown; scale: not opaque -> unknown
    np.testing.assert_array_equal(trinary.cells[0], [FREE, UNKNOWN, OCCUPIED])
    np.testing.assert_array_equal(scale.cells[0], [FREE, UNKNOWN, OCCUPIED])


def test_the_unknown_grey_reads_back_free_under_map_servers_old_default_threshold(tmp_path: Path) -> None:
    """nav2's map_saver wrote free_thresh 0.25 until 2025; with it, 205 (occ 0.196) is free, as map_server says."""
    yaml_path = write_map(tmp_path, Image.fromarray(np.array([[205]], np.uint8), mode="L"))
    yaml_path.write_text(yaml_path.read_text().replace("free_thresh: 0.196", "free_thresh: 0.25"))
    assert load_map(yaml_path).cells[0, 0] == FREE


def _one_line_map_error(path: Path, match: str) -> None:
    with pytest.raises(MapError, match=match) as info:
        load_map(path)
    assert "\n" not in str(info.value)


def test_a_missing_or_unreadable_map_file_is_one_line(tmp_path: Path) -> None:
    _one_line_map_error(tmp_path / "nowhere.yaml", "does not exist")
    broken = tmp_path / "broken.yaml"
    broken.write_text("image: [unclosed\n")
    _one_line_map_error(broken, "not valid YAML")
    scalar = tmp_path / "scalar.yaml"
    scalar.write_text("just a string\n")
    _one_line_map_error(scalar, "not a map_server YAML")


def test_a_yaml_missing_fields_names_them(tmp_path: Path) -> None:
    partial = tmp_path / "partial.yaml"
    partial.write_text("image: m.pgm\nresolution: 0.05\n")
    _one_line_map_error(partial, "lacks 'origin', 'negate', 'occupied_thresh', 'free_thresh'")
    bad_origin = write_map(tmp_path, Image.fromarray(np.zeros((2, 2), np.uint8), mode="L"))
    bad_origin.write_text(bad_origin.read_text().replace("origin: [-1.5, 2.0, 0.0]", "origin: [1, 2]"))
    _one_line_map_error(bad_origin, "origin must be")


def test_a_missing_or_broken_image_is_one_line(tmp_path: Path) -> None:
    yaml_path = write_map(tmp_path, Image.fromarray(np.zeros((2, 2), np.uint8), mode="L"))
    (tmp_path / "m.pgm").unlink()
    _one_line_map_error(yaml_path, "m.pgm does not exist")
    (tmp_path / "m.pgm").write_bytes(b"this is no image")
    _one_line_map_error(yaml_path, "cannot be read as an image")


def test_an_image_of_another_size_than_its_header_declares_is_refused(tmp_path: Path) -> None:
    """map_server's YAML declares no size; the PGM header does (width, height), and a cut or padded file
    holds another number of pixels than it declares."""
    yaml_path = write_map(tmp_path, Image.fromarray(np.full((10, 12), 254, np.uint8), mode="L"))
    whole = (tmp_path / "m.pgm").read_bytes()
    (tmp_path / "m.pgm").write_bytes(whole[:-30])
    _one_line_map_error(yaml_path, r"declares 12 x 10 pixels .* but holds 90 bytes")
    (tmp_path / "m.pgm").write_bytes(whole + b"\0" * 12)
    _one_line_map_error(yaml_path, r"declares 12 x 10 pixels .* but holds 132 bytes")


def test_merged_rectangles_cover_exactly_the_wall_cells() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        mask = rng.random((int(rng.integers(1, 25)), int(rng.integers(1, 25)))) < rng.random()
        cover = np.zeros(mask.shape, int)
        for r0, c0, r1, c1 in merge_runs(mask):
            cover[r0:r1, c0:c1] += 1
        np.testing.assert_array_equal(cover, mask)
    box = np.zeros((12, 12), bool)
    box[2:9, 3:7] = True
    assert merge_runs(box).tolist() == [[2, 3, 9, 7]]  # a wall drawn as a box is one shape


def two_rooms(door: bool) -> OccupancyMap:
    """4 m x 2 m, a wall across x = 2 m (with a 0.6 m door at the top when ``door``), walls all round."""
    cells = np.zeros((40, 80), np.int8)
    cells[[0, -1], :] = OCCUPIED
    cells[:, [0, -1]] = OCCUPIED
    cells[:, 39:41] = OCCUPIED
    if door:
        cells[27:39, 39:41] = FREE
    return OccupancyMap(cells, 0.05, (0.0, 0.0, 0.0))


def test_the_free_space_distance_around_a_wall_is_the_path_length_not_the_straight_line() -> None:
    free_space = FreeSpace(two_rooms(door=True), 0.15)
    start, goal = np.array([1.2, 0.6]), np.array([2.8, 0.6])
    distance, descent = free_space.fields(goal[None, :]).read(start[None, :])
    # A robot centre's shortest path stays 0.15 m off the wall: from the start along a tangent to the
    # circle round the jamb's corner (1.95, 1.35), over its top and the 0.1 m wall, and down the mirror image.
    r, corner = 0.15, np.array([1.95, 1.35])
    d = float(np.linalg.norm(start - corner))
    away = math.atan2(*(start - corner)[::-1])
    arc = (away - math.acos(r / d) + 2 * math.pi) - math.pi / 2
    path = 2 * (math.sqrt(d * d - r * r) + r * arc) + 0.1
    # 2.48 m; the field reads 2.64 m: fast marching at 0.1 m cells overstates the way round a corner by a few %
    assert distance[0, 0] == pytest.approx(path, rel=0.08)
    assert distance[0, 0] > np.linalg.norm(goal - start) + 0.8  # not the straight line through the wall (1.6 m)
    assert descent[0, 0, 1] > 0.7  # the way to the goal starts upwards, towards the door


def test_no_free_space_and_an_unreachable_target_are_refused() -> None:
    with pytest.raises(MapError, match="no free space for a robot"):
        FreeSpace(OccupancyMap(np.full((30, 30), OCCUPIED, np.int8), 0.05), 0.15)
    corridor = np.zeros((5, 40), np.int8)  # 0.25 m wide: free cells, but no room for a 0.15 m robot
    with pytest.raises(MapError, match="no free space for a robot"):
        FreeSpace(OccupancyMap(corridor, 0.05), 0.15)
    free_space = FreeSpace(two_rooms(door=False), 0.15)
    left, right = np.array([[1.0, 1.0]]), np.array([[3.0, 1.0]])
    assert free_space.reaches(left)[0] != free_space.reaches(right)[0]  # only the larger room is shared


def test_placement_keeps_every_target_reachable_from_every_robot() -> None:
    occupancy = two_rooms(door=False)  # the rooms are apart: everything must land in one of them
    free_space = FreeSpace(occupancy, 0.15)
    labels, _ = ndimage.label(free_space.clearance > 0.15)
    for seed in range(20):
        rng = np.random.default_rng(seed)
        points = np.concatenate([free_space.place(rng, 4, 0.3, "robots"), free_space.place(rng, 4, 0.0, "targets")])
        rows, cols, inside = free_space.cell_of(points)
        assert inside.all()
        assert len(set(labels[rows, cols].tolist()) - {0}) == 1 and (labels[rows, cols] > 0).all()


def test_more_robots_than_the_map_holds_are_refused() -> None:
    small = np.zeros((24, 24), np.int8)  # 1.2 m x 1.2 m
    small[[0, -1], :] = OCCUPIED
    small[:, [0, -1]] = OCCUPIED
    free_space = FreeSpace(OccupancyMap(small, 0.05), 0.15)
    with pytest.raises(MapError, match=r"holds only .* robots .* not 30"):
        free_space.place(np.random.default_rng(0), 30, 0.3, "robots")


def test_random_maps_are_a_function_of_the_seed_and_walled_all_round() -> None:
    a, b = random_map(np.random.default_rng(7)), random_map(np.random.default_rng(7))
    np.testing.assert_array_equal(a.cells, b.cells)
    assert not np.array_equal(a.cells, random_map(np.random.default_rng(8)).cells)
    assert (a.cells[[0, -1], :] == OCCUPIED).all() and (a.cells[:, [0, -1]] == OCCUPIED).all()
    assert a.bounds == pytest.approx((-3.0, -3.0, 3.0, 3.0))
