"""Planar laser scans on an occupancy map, every robot and beam at once: what ``sensor_msgs/LaserScan`` carries.

Beam k of K points at ``angle_min + k * angle_increment`` with ``angle_min = -pi`` and ``angle_increment
= 2 pi / K`` (counter-clockwise, 360 degrees), measured in the frame the caller gives: the map's axes
for the observation, the robot's heading for a LaserScan in ``robot<N>/base_scan``. A beam returns the
distance to the first wall cell (any cell that is not free, and everything outside the map) or other
robot (a disc) it meets, capped at ``range_max``; ``hit`` tells whether it met anything.

Walls, cast on the grid: a ray from a cell's centre crosses a fixed sequence of cells, so for each of
B directions the sequence and the distance at which the ray enters each cell are tabulated once
(an Amanatides-Woo traversal); a scan then gathers those cells of the wall grid for all N x K beams in
one call and takes the first wall. A beam starts from its robot's cell centre and its range is moved
by the robot's offset from that centre along the beam, and an arbitrary beam angle uses the nearest
of the B directions, which are close enough that the beam's end moves sideways by at most half a
cell at ``range_max``: ranges are accurate to the cell size (exact for a beam that meets a wall face
square on), with no per-beam Python loop (a pymunk ``segment_query_first`` per beam costs ~5 us,
1.3 ms per step for 8 robots of 32 beams before any other work).

Robots, analytically: the first intersection of each beam with each other robot's disc.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from tdec_sim.core.maps import OccupancyMap

ANGLE_MIN = -math.pi


def beam_angles(num_beams: int) -> np.ndarray:
    """[K] beam angles (rad) relative to the scan's frame: -pi, then counter-clockwise at 2 pi / K."""
    return ANGLE_MIN + (2.0 * math.pi / num_beams) * np.arange(num_beams)


@dataclass(frozen=True)
class ScanResult:
    """N robots' scans of K beams."""

    ranges: np.ndarray  # [N, K] metres, capped at range_max
    hit: np.ndarray  # [N, K] bool: the beam met a wall or robot within range_max
    robot: np.ndarray  # [N, K] int: the robot (0-based) the beam met, -1 for a wall or nothing


@functools.cache
def _ray_tables(reach: float, bins: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per direction b (angle -pi + 2 pi b / bins): the cells a ray from a cell centre crosses within
    ``reach`` cells, as (dx, dy) offsets [B, S], and the distance (cells) at which it enters each [B, S].

    Rows are padded to one length by repeating their last cell, which changes no first hit. The ray's
    own cell (offset 0) enters at +inf: a robot centre never lies in a wall cell, so a row whose first
    wall is "the origin" is a row with no wall in reach, and a scan needs no separate hit test.
    """
    rows = []
    for b in range(bins):
        angle = ANGLE_MIN + 2.0 * math.pi * b / bins
        u = (math.cos(angle), math.sin(angle))
        times, axes = [np.zeros(0)], [np.zeros(0, np.intp)]
        for axis in (0, 1):
            if abs(u[axis]) > 1e-12:  # crossings of the cell borders across this axis, the first half a cell away
                t = (np.arange(1, math.ceil(reach * abs(u[axis]) + 0.5) + 1) - 0.5) / abs(u[axis])
                t = t[t <= reach]
                times.append(t)
                axes.append(np.full(len(t), axis))
        t, axis = np.concatenate(times), np.concatenate(axes)
        order = np.argsort(t, kind="stable")
        t, axis = t[order], axis[order]
        dx = np.cumsum(axis == 0) * int(np.sign(u[0]))
        dy = np.cumsum(axis == 1) * int(np.sign(u[1]))
        rows.append((np.concatenate([[0], dx]), np.concatenate([[0], dy]), np.concatenate([[np.inf], t])))
    width = max(len(r[0]) for r in rows)
    dx, dy, entry = (np.array([np.pad(r[i], (0, width - len(r[i])), mode="edge") for r in rows]) for i in range(3))
    return dx.astype(np.intp), dy.astype(np.intp), entry


class Scanner:
    """K-beam scans on one map: walls on its grid, robots as discs (see the module docstring)."""

    def __init__(self, occupancy: OccupancyMap, num_beams: int = 32, range_max: float = 3.5) -> None:
        if num_beams < 1 or not (math.isfinite(range_max) and range_max > 0.0):
            raise ValueError(f"a scan needs at least one beam and a positive range, got {num_beams}, {range_max}")
        self.num_beams = num_beams
        self.range_max = range_max
        self.angle_min = ANGLE_MIN
        self.angle_increment = 2.0 * math.pi / num_beams
        self.angle_max = ANGLE_MIN + (num_beams - 1) * self.angle_increment
        self.angles = beam_angles(num_beams)
        res = occupancy.resolution
        reach = range_max / res + 1.0  # cells; the extra one covers the robot's offset from its cell centre
        per_beam = max(1, math.ceil(2.0 * math.pi * range_max / res / num_beams))
        self._bins = num_beams * per_beam  # sideways error at range_max <= pi * range_max / bins <= res / 2
        dx, dy, entry = _ray_tables(reach, self._bins)
        pad = math.ceil(reach) + 2
        walls = np.pad(~occupancy.free, pad, constant_values=True)  # outside the map is wall
        self._walls = walls.ravel()
        self._flat = dy * walls.shape[1] + dx  # [B, S] flat offsets in the padded grid
        self._entry = entry * res  # [B, S] metres
        x0, y0, _ = occupancy.origin
        self._res = res
        self._shift = np.array([x0 / res - pad, y0 / res - pad])
        self._strides = np.array([1.0, walls.shape[1]])
        bin_angles = ANGLE_MIN + (2.0 * math.pi / self._bins) * np.arange(self._bins)
        self._bin_dirs = np.stack([np.cos(bin_angles), np.sin(bin_angles)], axis=1) * res
        map_bins = np.arange(num_beams) * per_beam  # map-aligned beams are exact table directions
        self._map_flat = self._flat[map_bins][None, :, :]
        self._map_entry = self._entry[map_bins].ravel()
        self._map_dirs = np.stack([np.cos(self.angles), np.sin(self.angles)], axis=1)
        self._row_starts = np.arange(num_beams) * self._flat.shape[1]
        # From a point's offset f in [0, 1)^2 within its cell, its offset from the centre along each beam (m)
        self._map_along, self._map_centre = self._map_dirs.T * res, self._map_dirs.sum(axis=1) * 0.5 * res

    def ranges(self, positions: np.ndarray, robot_radius: float, headings: np.ndarray | None = None) -> np.ndarray:
        """[N, K] ranges (m, capped at ``range_max``) of robots at ``positions`` [N, 2] among the walls and
        each other (discs of ``robot_radius``); the observation's scan, computed with few numpy calls.

        ``headings`` [N] (rad) turns each robot's beams with it (a LaserScan in its base frame); None
        points them along the map's axes.
        """
        positions = np.asarray(positions, np.float64)
        walls, dirs = self._walls_and_dirs(positions, headings)
        crossings = self._robot_crossings(positions, dirs, robot_radius)
        robots = np.minimum.reduce(crossings, axis=1, where=crossings > 0.0, initial=np.inf)  # the nearest disc hit
        return np.minimum(np.minimum(walls, robots, out=walls), self.range_max, out=walls)

    def scan(self, positions: np.ndarray, robot_radius: float, headings: np.ndarray | None = None) -> ScanResult:
        """:meth:`ranges`, with what each beam met: for a LaserScan (no return: ``hit`` False) and markers."""
        positions = np.asarray(positions, np.float64)
        walls, dirs = self._walls_and_dirs(positions, headings)
        crossings = self._robot_crossings(positions, dirs, robot_radius)
        robots = np.where(crossings > 0.0, crossings, np.inf)  # [i, j, k]: inf where beam k of i misses j
        nearest = robots.argmin(axis=1)
        robot_range = np.take_along_axis(robots, nearest[:, None, :], axis=1)[:, 0, :]
        nearer = robot_range < walls
        ranges = np.minimum(np.where(nearer, robot_range, walls), self.range_max)
        return ScanResult(ranges, np.minimum(walls, robot_range) <= self.range_max, np.where(nearer, nearest, -1))

    def _walls_and_dirs(self, positions: np.ndarray, headings: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """[N, K] distance along each beam to the first wall (inf for none within reach), and the beams'
        directions ([K, 2] shared, or [N, K, 2])."""
        cells = positions / self._res - self._shift
        whole = np.floor(cells)
        base = (whole @ self._strides).astype(np.intp)[:, None, None]
        frac = cells - whole
        if headings is None:
            first = self._walls.take(base + self._map_flat).argmax(axis=2)  # [N, K]: first wall among crossed cells
            along = frac @ self._map_along - self._map_centre
            return np.maximum(self._map_entry[self._row_starts + first] - along, 0.0), self._map_dirs
        angles = np.asarray(headings, np.float64)[:, None] + self.angles[None, :]
        bins = np.rint((angles - ANGLE_MIN) * (self._bins / (2.0 * math.pi))).astype(np.intp) % self._bins
        first = self._walls[base + self._flat[bins]].argmax(axis=2)
        along = np.einsum("nd,nkd->nk", frac - 0.5, self._bin_dirs[bins])
        dirs = np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        return np.maximum(self._entry[bins, first] - along, 0.0), dirs

    @staticmethod
    @functools.cache
    def _not_self(n: int) -> np.ndarray:
        """[n, n, 1]: -inf on the diagonal, so that a robot's own disc is never hit."""
        return np.where(np.eye(n, dtype=bool), -np.inf, 0.0)[:, :, None]

    def _robot_crossings(self, positions: np.ndarray, dirs: np.ndarray, radius: float) -> np.ndarray:
        """[i, j, k]: where robot i's beam k, as a line, first crosses robot j's circle (m along the beam):
        a hit where it is positive, NaN where the line misses it (always for j = i).

        ``positions``: [N, 2] float64. ``dirs``: beam directions [K, 2] shared by every robot, or [N, K, 2]
        per robot. A beam from inside another disc (robots never overlap that far) is not reported.
        """
        rel = positions[None, :, :] - positions[:, None, :]  # [i, j]: robot j seen from robot i
        along = rel @ dirs.T if dirs.ndim == 2 else np.einsum("ijd,ikd->ijk", rel, dirs)  # [i, j, k]
        clear = radius * radius - np.add.reduce(rel * rel, axis=2, keepdims=True) + self._not_self(len(positions))
        with np.errstate(invalid="ignore"):
            return along - np.sqrt(along * along + clear)  # NaN where the beam's line misses the disc


def resample_scan(ranges: np.ndarray, angle_min: float, angle_increment: float, range_min: float,
                  range_max: float, heading: float, num_beams: int, scan_range: float) -> np.ndarray:
    """A real LaserScan (in the robot's frame, at ``heading`` rad in the map) as the observation's K beams.

    Map-aligned beam k reads the real beam nearest to its direction; readings that are not finite or
    lie outside [range_min, range_max] (REP 117's "no return") read as ``scan_range``, as do readings
    beyond it. With a 360-beam sensor the nearest beam is within half a degree.
    """
    ranges = np.asarray(ranges, np.float64)
    wanted = beam_angles(num_beams) - heading - angle_min
    index = np.rint(wanted / angle_increment).astype(np.intp)
    if abs(len(ranges) * angle_increment - 2.0 * math.pi) < 1e-6:  # a full turn wraps round
        index %= len(ranges)
    valid = (index >= 0) & (index < len(ranges))
    picked = np.full(num_beams, np.inf)
    picked[valid] = ranges[index[valid]]
    good = np.isfinite(picked) & (picked >= range_min) & (picked <= range_max)
    return np.where(good, np.minimum(picked, scan_range), scan_range)
