"""Occupancy maps in map_server's format, random maps, and the free space a disc robot can use.

* :class:`OccupancyMap` -- a grid of ``nav_msgs/OccupancyGrid`` values (0 free, 100 occupied, -1 unknown,
  1..99 in map_server's ``scale`` mode) with its resolution (m/cell) and origin (x, y, yaw): the pose of
  the lower-left cell's corner. Row 0 is the bottom of the map (the smallest y), as in OccupancyGrid's
  ``data``, so ``cells.ravel()`` is that message's payload.
* :func:`load_map` reads a map_server YAML and its PGM/PNG exactly as ``nav2_map_server`` does
  (``map_io.cpp``): a pixel's shade is the mean of its channels (plus the alpha in ``trinary`` mode
  when the image has one), its occupancy is ``1 - shade`` (``shade`` when ``negate``), and ``mode``
  thresholds it (``trinary``: above ``occupied_thresh`` 100, below ``free_thresh`` 0, else -1;
  ``scale``: the same, with values between mapped linearly to 0..100 and non-opaque pixels -1;
  ``raw``: the shade times 255 when it lies in 0..100, else -1). Image row 0 is the top of the map.
* :func:`save_map` writes what ``map_saver`` writes: a trinary PGM (0 occupied, 254 free, 205 unknown)
  and a YAML with the thresholds map_saver puts in trinary mode (0.65, 0.196), so that 205 reads
  back as unknown; unlike map_saver's emitter (3 significant digits) numbers are written in full, so a
  save-load round trip is exact.
* :func:`random_map` draws a walled room with partition walls with doors, a corridor and boxes.
* :class:`FreeSpace` -- where a robot of a given radius fits on a map and which part is connected:
  placement, reachability checks and :class:`DistanceFields`, the free-space (geodesic) distance to
  each target by the fast marching method (scikit-fmm).

The worlds count a cell as free only when its value is 0: unknown and any occupancy above 0 are
walls, and so is everything outside the map. A bad map file raises :class:`MapError`, whose message
is one line that says what is wrong and what to do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy import ndimage

from tdec_sim.core.errors import ScenarioError

OCCUPIED, FREE, UNKNOWN = 100, 0, -1  # nav_msgs/OccupancyGrid's values
MAP_MODES = ("trinary", "scale", "raw")
REQUIRED_KEYS = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
# map_saver's trinary pixels and the thresholds it writes beside them (nav2 since 2025: 205 reads back as unknown)
SAVED_OCCUPIED, SAVED_FREE, SAVED_UNKNOWN = 0, 254, 205
SAVED_OCCUPIED_THRESH, SAVED_FREE_THRESH = 0.65, 0.196
# GraphicsMagick's quantum in nav2 builds is 16-bit: an 8-bit sample s reads as s * 257 of 65535.
_QUANTUM_MAX = 65535.0
FIELD_CELL = 0.1  # metres: the distance fields' cell is the smallest multiple of the map's at least this large
SPAWN_CLEARANCE_CELLS = 1.0  # robots and targets start this many map cells further from walls than the radius
_PLACEMENT_TRIES = 2_000  # per disc, as B's rejection sampling


class MapError(ScenarioError):
    """A map that cannot be used: one line saying what is wrong and what to do (``tdec`` exits 2 on it)."""


def _one_line(text: object) -> str:
    return " ".join(str(text).split())


@dataclass(frozen=True, eq=False)
class OccupancyMap:
    """An occupancy grid in OccupancyGrid's order (row 0 at the origin's y), resolution in m/cell."""

    cells: np.ndarray  # [H, W] int8: 0 free, 100 occupied, -1 unknown (1..99: scale mode)
    resolution: float
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # x, y (m) and yaw (rad) of the lower-left corner

    def __post_init__(self) -> None:
        cells = np.asarray(self.cells)
        if cells.ndim != 2 or cells.size == 0:
            raise MapError(f"a map needs a 2-D grid of at least one cell, got shape {cells.shape}")
        if not (math.isfinite(self.resolution) and self.resolution > 0.0):
            raise MapError(f"map resolution must be a positive number of metres per cell, got {self.resolution}")
        if len(self.origin) != 3 or not all(math.isfinite(v) for v in self.origin):
            raise MapError(f"map origin must be three finite numbers [x, y, yaw], got {self.origin}")
        object.__setattr__(self, "cells", cells.astype(np.int8, copy=False))
        object.__setattr__(self, "origin", tuple(float(v) for v in self.origin))

    @property
    def height(self) -> int:
        return int(self.cells.shape[0])

    @property
    def width(self) -> int:
        return int(self.cells.shape[1])

    @property
    def free(self) -> np.ndarray:
        """[H, W] bool: known free cells (value 0); unknown and occupied cells are walls."""
        return self.cells == FREE

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) in metres (yaw 0)."""
        x0, y0, _ = self.origin
        return x0, y0, x0 + self.width * self.resolution, y0 + self.height * self.resolution

    def wall_rectangles(self) -> np.ndarray:
        """[R, 4] (x_min, y_min, x_max, y_max) in metres: the not-free cells as few axis-aligned boxes."""
        rows = merge_runs(~self.free).astype(np.float64)  # (row0, col0, row1, col1), ends exclusive
        x0, y0, _ = self.origin
        r = self.resolution
        return np.stack([x0 + rows[:, 1] * r, y0 + rows[:, 0] * r, x0 + rows[:, 3] * r, y0 + rows[:, 2] * r], axis=1)


def merge_runs(mask: np.ndarray) -> np.ndarray:
    """[R, 4] int (row0, col0, row1, col1), ends exclusive: the True cells of ``mask`` as disjoint rectangles.

    Greedy run merging: each row's runs of True cells, a run extending the rectangle below it when it
    spans exactly the same columns in the row before. A wall drawn as a box becomes one rectangle, so
    the physics gets few shapes and covers exactly the cells the grid calls walls.
    """
    mask = np.asarray(mask, bool)
    padded = np.zeros((mask.shape[0], mask.shape[1] + 2), np.int8)
    padded[:, 1:-1] = mask
    edges = np.diff(padded, axis=1)
    rows, starts = np.nonzero(edges == 1)
    ends = np.nonzero(edges == -1)[1]  # the same rows in the same order: every run starts before it ends
    order = np.lexsort((rows, ends, starts))  # runs of equal columns together, by row
    rows, starts, ends = rows[order], starts[order], ends[order]
    if len(rows) == 0:
        return np.zeros((0, 4), np.int64)
    new = np.ones(len(rows), bool)  # a run that does not continue the one before it starts a rectangle
    new[1:] = (starts[1:] != starts[:-1]) | (ends[1:] != ends[:-1]) | (rows[1:] != rows[:-1] + 1)
    first = np.flatnonzero(new)
    last = np.append(first[1:], len(rows)) - 1
    rects = np.stack([rows[first], starts[first], rows[last] + 1, ends[first]], axis=1)
    return rects[np.lexsort((rects[:, 1], rects[:, 0]))].astype(np.int64).reshape(-1, 4)


def _yaml_number(doc: dict, key: str, path: Path) -> float:
    value = doc[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise MapError(f"map file {path}: {key!r} must be a number, got {value!r}")
    return float(value)


def _read_yaml(path: Path) -> dict:
    if not path.is_file():
        raise MapError(f"map file {path} does not exist; pass the path of a map_server YAML (e.g. map.yaml "
                       f"beside its map.pgm)")
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise MapError(f"map file {path} cannot be read ({_one_line(exc)}); check its permissions") from None
    except yaml.YAMLError as exc:
        raise MapError(f"map file {path} is not valid YAML ({_one_line(exc)}); fix it or save the map again "
                       f"with map_saver") from None
    if not isinstance(doc, dict):
        raise MapError(f"map file {path} is not a map_server YAML (a mapping with {', '.join(REQUIRED_KEYS)}); "
                       f"got {type(doc).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in doc]
    if missing:
        raise MapError(f"map file {path} lacks {', '.join(repr(k) for k in missing)}; a map_server YAML needs "
                       f"{', '.join(REQUIRED_KEYS)} (mode is optional)")
    return doc


def _check_pgm_size(path: Path) -> None:
    """A binary PGM must hold exactly the width x height samples its header declares (Pillow pads a short one)."""
    data = path.read_bytes()
    if not data.startswith(b"P5"):
        return
    fields, pos = [], 2
    while len(fields) < 3:
        while pos < len(data) and data[pos : pos + 1].isspace():
            pos += 1
        if data[pos : pos + 1] == b"#":
            pos = data.find(b"\n", pos) + 1 or len(data)
            continue
        end = pos
        while end < len(data) and data[end : end + 1].isdigit():
            end += 1
        if end == pos:
            raise MapError(f"map image {path} has a broken PGM header; save the map again with map_saver")
        fields.append(int(data[pos:end]))
        pos = end
    width, height, maxval = fields
    expected = width * height * (2 if maxval > 255 else 1)
    held = len(data) - pos - 1  # one whitespace byte ends the header
    if held != expected:
        raise MapError(f"map image {path} declares {width} x {height} pixels ({expected} bytes) but holds {held} "
                       f"bytes; it was cut short or written with the wrong size: save the map again")


def _image_occupancy(path: Path, mode: str, negate: bool, occupied_thresh: float, free_thresh: float) -> np.ndarray:
    """[H, W] int8 cells in OccupancyGrid order from the image at ``path``, as nav2's ``loadMapFromFile``."""
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise MapError(f"map image {path} does not exist; the YAML's 'image' is relative to the YAML's folder")
    _check_pgm_size(path)
    try:
        with Image.open(path) as img:
            img.load()
            image = img.copy()
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise MapError(f"map image {path} cannot be read as an image ({_one_line(exc)}); save it as PGM or "
                       f"PNG") from None
    if image.mode == "P":
        image = image.convert("RGBA" if "transparency" in image.info else "RGB")
    elif image.mode == "1":
        image = image.convert("L")
    elif image.mode == "PA":
        image = image.convert("RGBA")
    sixteen = image.mode in ("I", "I;16", "I;16B", "I;16L", "I;16N")
    samples = np.asarray(image, dtype=np.float64)
    quantum = samples if sixteen else samples * 257.0  # GraphicsMagick's 16-bit quantum
    if quantum.ndim == 2:
        quantum = quantum[:, :, None]
    bands = quantum.shape[2]
    has_alpha = image.mode in ("LA", "RGBA")
    colour = quantum[:, :, : bands - 1] if has_alpha else quantum
    if colour.shape[2] == 1:
        colour = np.repeat(colour, 3, axis=2)  # red, green and blue of a grey pixel
    alpha = quantum[:, :, bands - 1] if has_alpha else np.full(quantum.shape[:2], _QUANTUM_MAX)
    channels = [colour[:, :, 0], colour[:, :, 1], colour[:, :, 2]]
    if mode == "trinary" and has_alpha:
        channels.append(alpha)  # map_server averages the alpha in, in trinary mode
    shade = (sum(channels) / len(channels)) / _QUANTUM_MAX
    occ = shade if negate else 1.0 - shade
    if mode == "trinary":
        cells = np.where(occupied_thresh < occ, OCCUPIED, np.where(occ < free_thresh, FREE, UNKNOWN))
    elif mode == "scale":
        span = occupied_thresh - free_thresh
        between = np.rint((occ - free_thresh) / (span if span != 0.0 else 1.0) * 100.0)
        cells = np.where(occupied_thresh < occ, OCCUPIED, np.where(occ < free_thresh, FREE, between))
        cells = np.where(alpha != _QUANTUM_MAX, UNKNOWN, cells)
    else:
        percent = np.floor(shade * 255.0 + 0.5)  # std::round of a non-negative value
        cells = np.where((percent >= FREE) & (percent <= OCCUPIED), percent, UNKNOWN)
    return np.flipud(cells).astype(np.int8)  # image row 0 is the top of the map


def load_map(yaml_path: str | Path) -> OccupancyMap:
    """The map of a map_server YAML and its image (PGM, PNG, ...), read as ``nav2_map_server`` reads it."""
    path = Path(yaml_path)
    doc = _read_yaml(path)
    image_name = doc["image"]
    if not isinstance(image_name, str) or not image_name:
        raise MapError(f"map file {path}: 'image' must name the map's image file, got {image_name!r}")
    mode = doc.get("mode", "trinary")
    if mode not in MAP_MODES:
        raise MapError(f"map file {path}: mode must be one of {', '.join(MAP_MODES)}, got {mode!r}")
    resolution = _yaml_number(doc, "resolution", path)
    if resolution <= 0.0:
        raise MapError(f"map file {path}: resolution must be positive (metres per pixel), got {resolution}")
    origin = doc["origin"]
    if not isinstance(origin, list) or len(origin) != 3:
        raise MapError(f"map file {path}: origin must be [x, y, yaw], got {origin!r}")
    origin_values = tuple(_yaml_number({"origin": v}, "origin", path) for v in origin)
    negate = doc["negate"]
    if not isinstance(negate, bool | int):
        raise MapError(f"map file {path}: negate must be 0 or 1, got {negate!r}")
    thresholds = _yaml_number(doc, "occupied_thresh", path), _yaml_number(doc, "free_thresh", path)
    image_path = Path(image_name) if image_name.startswith("/") else path.parent / image_name
    cells = _image_occupancy(image_path, mode, bool(negate), *thresholds)
    return OccupancyMap(cells, resolution, origin_values)


def _number_text(value: float) -> str:
    return repr(float(value)) if not float(value).is_integer() else str(int(value))


def save_map(occupancy: OccupancyMap, yaml_path: str | Path) -> Path:
    """Write ``occupancy`` as map_saver does in trinary mode: ``<stem>.pgm`` beside ``yaml_path``; returns it.

    Cells of 0..25 are free (254), 65..100 occupied (0), the rest unknown (205): map_saver's default
    thresholds, applied before its fixed YAML thresholds of 0.65 and 0.196.
    """
    from PIL import Image

    path = Path(yaml_path)
    image_path = path.with_suffix(".pgm")
    cells = occupancy.cells.astype(np.int16)
    pixels = np.full(cells.shape, SAVED_UNKNOWN, np.uint8)
    known = (cells >= 0) & (cells <= 100)
    pixels[known & (cells <= 25)] = SAVED_FREE
    pixels[known & (cells >= 65)] = SAVED_OCCUPIED
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.flipud(pixels), mode="L").save(image_path)
    x, y, yaw = occupancy.origin
    path.write_text(
        f"image: {image_path.name}\n"
        "mode: trinary\n"
        f"resolution: {_number_text(occupancy.resolution)}\n"
        f"origin: [{_number_text(x)}, {_number_text(y)}, {_number_text(yaw)}]\n"
        "negate: 0\n"
        f"occupied_thresh: {SAVED_OCCUPIED_THRESH}\n"
        f"free_thresh: {SAVED_FREE_THRESH}\n"
    )
    return image_path


@dataclass(frozen=True)
class RandomMapSpec:
    """The random rooms' recipe (lengths in metres): walls one or two cells thick, as real maps draw them.

    Each map: an outer wall; ``partitions`` walls across the room (horizontal or vertical, at 30-70 %
    of its side) with one or two doors each; with probability ``corridor_chance`` a corridor (two
    parallel walls ``corridor_width`` apart); and ``boxes`` boxes (shelves, crates) with sides in
    ``box_side``. At the defaults, about 13 % of a 6 m x 6 m room is occupied.
    """

    size: float = 6.0
    resolution: float = 0.05
    wall_thickness: float = 0.1
    partitions: tuple[int, int] = (1, 2)  # inclusive range
    door_width: tuple[float, float] = (0.7, 1.0)
    corridor_chance: float = 0.5
    corridor_width: tuple[float, float] = (0.8, 1.1)
    corridor_length: tuple[float, float] = (1.5, 3.0)
    boxes: tuple[int, int] = (3, 6)
    box_side: tuple[float, float] = (0.3, 0.8)


def random_map(rng: np.random.Generator, spec: RandomMapSpec = RandomMapSpec()) -> OccupancyMap:
    """A random square room of ``spec.size`` metres centred on the origin, drawn only from ``rng``."""
    n = max(8, round(spec.size / spec.resolution))
    cell = spec.size / n
    t = max(1, round(spec.wall_thickness / cell))
    occupied = np.zeros((n, n), bool)
    occupied[:t, :], occupied[-t:, :], occupied[:, :t], occupied[:, -t:] = True, True, True, True

    def cells(length: float) -> int:
        return max(1, round(length / cell))

    for _ in range(int(rng.integers(spec.partitions[0], spec.partitions[1] + 1))):
        at = int(rng.integers(round(0.3 * n), round(0.7 * n)))
        wall = np.ones(n, bool)
        for _ in range(int(rng.integers(1, 3))):
            width = cells(rng.uniform(*spec.door_width))
            start = int(rng.integers(t, n - t - width))
            wall[start : start + width] = False
        if rng.random() < 0.5:
            occupied[at : at + t, :] |= wall[None, :]
        else:
            occupied[:, at : at + t] |= wall[:, None]
    if rng.random() < spec.corridor_chance:
        width, length = cells(rng.uniform(*spec.corridor_width)), cells(rng.uniform(*spec.corridor_length))
        across = int(rng.integers(t, n - t - width - t))
        along = int(rng.integers(t, n - t - length))
        lanes = [slice(across, across + t), slice(across + width + t, across + width + 2 * t)]
        horizontal = rng.random() < 0.5
        for lane in lanes:
            if horizontal:
                occupied[lane, along : along + length] = True
            else:
                occupied[along : along + length, lane] = True
    for _ in range(int(rng.integers(spec.boxes[0], spec.boxes[1] + 1))):
        w, h = cells(rng.uniform(*spec.box_side)), cells(rng.uniform(*spec.box_side))
        c, r = int(rng.integers(t, n - t - w)), int(rng.integers(t, n - t - h))
        occupied[r : r + h, c : c + w] = True
    grid = np.where(occupied, OCCUPIED, FREE).astype(np.int8)
    half = 0.5 * n * cell
    return OccupancyMap(grid, cell, (-half, -half, 0.0))


class DistanceFields:
    """Each target's free-space distance over the map, read anywhere by bilinear interpolation.

    The fast marching method (scikit-fmm) solves the Eikonal equation |grad d| = 1 from each target
    over the cells a robot centre can occupy (walls inflated by the robot radius), so d is the length
    of the shortest path around walls; an 8-connected breadth-first search would overstate diagonal
    paths by up to 8 %. A straight-line distance would pay a robot for pressing against a wall that
    lies between it and its target; this one does not. Each field is stored as its excess over the
    straight line, ``d(x) - |x - T|`` (zero wherever the target is in plain view), so the reading is
    exact near its target, and the interpolated excess is smooth elsewhere. Cells a robot centre
    cannot occupy hold the value of the nearest open cell plus the straight distance to it, so a
    robot pushed against a wall reads a slightly longer way and a descent direction out of the wall.
    """

    def __init__(self, excess: np.ndarray, targets: np.ndarray, origin: tuple[float, float], cell: float,
                 longest: np.ndarray) -> None:
        self.excess = excess  # [M, h, w]: d - |x - T| at the field cells' centres
        self.targets = targets  # [M, 2]
        self.origin = origin  # lower-left corner of the field grid (m)
        self.cell = cell  # m
        self.longest = longest  # [M]: the largest distance of any open cell from each target
        _, h, w = excess.shape
        self._flat = excess.reshape(len(targets), -1)
        self._targets = targets @ np.array([1.0, 1j])  # [M] complex: x + iy
        self._shift = np.array(origin) / cell + 0.5  # cell-centre coordinates: u = x / cell - shift
        self._last = np.array([max(w - 2, 0), max(h - 2, 0)])
        self._strides = np.array([1, w])
        # flat offsets of the (row, col) corners (0, 0), (0, 1), (1, 0), (1, 1) of a bilinear cell
        right, up = (1 if w > 1 else 0), (w if h > 1 else 0)
        self._corners = np.array([0, right, up, up + right])[:, None]
        # Bilinear weights of the four corners as c0 + c1 fx + c2 fy + c3 fx fy: row 0 the value, row 1
        # the gradient as a complex number (d/dx + i d/dy, per metre).
        value = np.array([[1, 0, 0, 0], [-1, 1, 0, 0], [-1, 0, 1, 0], [1, -1, -1, 1]], np.float64).T
        d_dx = np.array([[-1, 1, 0, 0], [0, 0, 0, 0], [1, -1, -1, 1], [0, 0, 0, 0]], np.float64).T
        d_dy = np.array([[-1, 0, 1, 0], [1, -1, -1, 1], [0, 0, 0, 0], [0, 0, 0, 0]], np.float64).T
        self._weights = np.concatenate([value, (d_dx + 1j * d_dy) / cell])  # [8, 4]: corner x monomial

    def read(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances [P, M] (m) from ``points`` [P, 2] to every target, and the unit directions [P, M, 2]
        in which each falls fastest (zero at the target itself).

        Written for few numpy calls, as it runs for every robot at every step (2-D vectors as complex
        numbers). Outside the outermost cell centres the excess is extrapolated linearly, which only
        the map's border cells see.
        """
        points = np.asarray(points, np.float64)
        uv = points / self.cell - self._shift
        corner = np.minimum(np.maximum(uv, 0.0).astype(np.intp), self._last)
        frac = uv - corner
        monomials = np.empty((4, len(points)))
        monomials[0] = 1.0
        monomials[1:3] = frac.T
        np.multiply(frac[:, 0], frac[:, 1], out=monomials[3])
        weights = (self._weights @ monomials).reshape(2, 4, -1)  # [value | gradient, corner, P]
        corners = self._flat.take(corner @ self._strides + self._corners, axis=1)  # [M, 4, P]
        excess, gradient = np.einsum("mcp,wcp->wmp", corners, weights)  # [M, P] each
        as_complex = np.ascontiguousarray(points).view(np.complex128)[:, 0]  # x + iy, without a matmul
        rel = as_complex[None, :] - self._targets[:, None]  # [M, P]: A - T
        straight = np.abs(rel)
        gradient += rel / np.maximum(straight, 1e-12)  # the straight line's part (zero at the target)
        gradient /= -np.maximum(np.abs(gradient), 1e-12)
        descent = np.ascontiguousarray(gradient.T).view(np.float64).reshape(len(points), len(self.targets), 2)
        return (straight + excess.real).T, descent


class FreeSpace:
    """Where a disc robot of ``robot_radius`` fits on ``occupancy``, and the connected part robots share.

    A cell is open when its centre lies more than the radius from every wall face (outside the map is
    wall); robots and targets are placed in the largest 4-connected open region, so every target can
    be reached from every robot. Raises :class:`MapError` when no robot fits anywhere.
    """

    def __init__(self, occupancy: OccupancyMap, robot_radius: float, name: str = "the map") -> None:
        if abs(occupancy.origin[2]) > 1e-9:
            raise MapError(f"{name} has origin yaw {occupancy.origin[2]}: the world's walls are axis-aligned, so "
                           f"rotate the image instead and set yaw 0")
        self.map = occupancy
        self.name = name
        self.robot_radius = robot_radius
        res = occupancy.resolution
        padded = np.pad(occupancy.free, 1, constant_values=False)
        self.clearance = (ndimage.distance_transform_edt(padded)[1:-1, 1:-1] - 0.5) * res  # m to the nearest wall
        open_cells = self.clearance > robot_radius
        labels, count = ndimage.label(open_cells)
        if count == 0:
            raise MapError(f"{name} has no free space for a robot of radius {robot_radius} m (no free cell is "
                           f"{robot_radius} m from every wall); free more of it or use a smaller robot_radius")
        sizes = np.bincount(labels.ravel())[1:]
        self.reachable = labels == int(np.argmax(sizes)) + 1
        self.area = float(self.reachable.sum()) * res * res  # m2 a robot centre can reach
        spawn = self.reachable & (self.clearance > robot_radius + SPAWN_CLEARANCE_CELLS * res)
        self._spawn_cells = np.flatnonzero(spawn)
        self._fields_grid()

    def _fields_grid(self) -> None:
        """The coarser grid the distance fields live on: a field cell is open when any map cell in it is."""
        res = self.map.resolution
        f = max(1, math.ceil(FIELD_CELL / res - 1e-9))
        h, w = self.reachable.shape
        hh, ww = -(-h // f), -(-w // f)
        fine = np.zeros((hh * f, ww * f), bool)
        fine[:h, :w] = self.reachable
        self._open = fine.reshape(hh, f, ww, f).any(axis=(1, 3))
        self._cell = f * res
        x0, y0, _ = self.map.origin
        self._origin = (x0, y0)
        rows, cols = np.mgrid[0:hh, 0:ww]
        self._centres = np.stack([x0 + (cols + 0.5) * self._cell, y0 + (rows + 0.5) * self._cell], axis=-1)
        dist, nearest = ndimage.distance_transform_edt(~self._open, return_indices=True)
        self._nearest_open = nearest[0] * ww + nearest[1]  # [hh, ww] flat index of the nearest open field cell
        self._to_nearest = dist * self._cell

    def cell_of(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row, col) map cells of ``points`` [P, 2], and whether each lies on the map."""
        x0, y0, _ = self.map.origin
        res = self.map.resolution
        col = np.floor((np.asarray(points)[:, 0] - x0) / res).astype(np.intp)
        row = np.floor((np.asarray(points)[:, 1] - y0) / res).astype(np.intp)
        inside = (row >= 0) & (row < self.map.height) & (col >= 0) & (col < self.map.width)
        return row, col, inside

    def reaches(self, points: np.ndarray) -> np.ndarray:
        """[P] bool: a robot centre at each point lies in the open region that every robot shares."""
        row, col, inside = self.cell_of(points)
        ok = inside.copy()
        ok[inside] = self.reachable[row[inside], col[inside]]
        return ok

    def place(self, rng: np.random.Generator, count: int, separation: float, what: str) -> np.ndarray:
        """``count`` points in the shared open region, pairwise more than ``separation`` apart.

        Rejection sampling over the open cells (uniform within a cell), one point at a time, so a seed
        always yields the same layout. Raises :class:`MapError` when the map cannot hold them.
        """
        if len(self._spawn_cells) == 0:
            raise MapError(f"{self.name} has no free space to place {what} in (none of it is "
                           f"{self.robot_radius + SPAWN_CLEARANCE_CELLS * self.map.resolution:.2f} m from walls); "
                           f"use a map with more open floor")
        res = self.map.resolution
        x0, y0, _ = self.map.origin
        points = np.empty((count, 2))
        for k in range(count):
            for _ in range(_PLACEMENT_TRIES):
                flat = self._spawn_cells[rng.integers(len(self._spawn_cells))]
                row, col = divmod(int(flat), self.map.width)
                p = np.array([x0 + (col + rng.random()) * res, y0 + (row + rng.random()) * res])
                d = points[:k] - p
                if k == 0 or separation <= 0.0 or (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]).min() > separation ** 2:
                    points[k] = p
                    break
            else:
                raise MapError(f"{self.name} holds only {k} {what} {separation:.2f} m apart in its "
                               f"{self.area:.1f} m2 of free space, not {count}; use fewer or a larger map")
        return points

    def fields(self, targets: np.ndarray) -> DistanceFields:
        """The free-space distance fields of ``targets`` [M, 2] (each inside the shared open region)."""
        import skfmm

        targets = np.asarray(targets, np.float64).reshape(-1, 2)
        h = self._cell
        mask = ~self._open
        excess = np.empty((len(targets), *self._open.shape))
        longest = np.empty(len(targets))
        for k, target in enumerate(targets):
            straight = np.hypot(self._centres[..., 0] - target[0], self._centres[..., 1] - target[1])
            phi = straight - h  # the front starts on a circle of one cell round T
            # (when every open cell lies within a cell of the target there is nothing to march; the test on
            # the plain array: a masked comparison costs ~0.1 ms)
            if (phi[self._open] > 0.0).any():
                far = np.ma.filled(skfmm.distance(np.ma.MaskedArray(phi, mask), dx=h), 0.0) + h
            else:
                far = straight.copy()
            far = np.where(mask, far.ravel()[self._nearest_open] + self._to_nearest, far)
            longest[k] = float(far[self._open].max())
            excess[k] = np.maximum(far - straight, 0.0)
        return DistanceFields(excess, targets, self._origin, h, longest)
