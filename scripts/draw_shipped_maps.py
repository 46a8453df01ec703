"""Draw the two maps tdec_sim ships (tdec_sim/maps/): a warehouse with aisles of shelves, and rooms joined by doors.

Hand-coded geometry in metres, rasterised at 0.05 m per cell and written with ``save_map``, i.e. as
map_saver writes a map that slam_toolbox built: a trinary PGM (0 wall, 254 free, 205 unknown) and its
YAML. As in a real scan-built map, the outer wall is a few cells thick and the floor beyond it was
never seen (unknown, which the world counts as wall). Deterministic: running it again rewrites the
same bytes.

Run: ``python scripts/draw_shipped_maps.py`` (then ``bash scripts/setup.sh`` installs them).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tdec_sim.core.maps import FREE, OCCUPIED, UNKNOWN, OccupancyMap, save_map

RESOLUTION = 0.05
UNSEEN = 0.25  # m of unknown floor round the outer wall
OUTER = 0.15  # m: the outer wall's thickness (3 cells)
INNER = 0.10  # m: interior walls (2 cells)
MAPS = Path(__file__).resolve().parents[1] / "tdec_sim" / "maps"

Box = tuple[float, float, float, float]  # x_min, y_min, x_max, y_max inside the walls, metres


def draw(width: float, height: float, walls: list[Box]) -> OccupancyMap:
    """A ``width`` x ``height`` m floor inside an outer wall, the boxes in ``walls`` drawn as wall."""
    margin = UNSEEN + OUTER
    cols, rows = round((width + 2 * margin) / RESOLUTION), round((height + 2 * margin) / RESOLUTION)
    cells = np.full((rows, cols), UNKNOWN, np.int8)

    def fill(box: Box, value: int) -> None:
        x0, y0, x1, y1 = (round((v + margin) / RESOLUTION) for v in box)
        cells[y0:y1, x0:x1] = value

    fill((-OUTER, -OUTER, width + OUTER, height + OUTER), OCCUPIED)
    fill((0.0, 0.0, width, height), FREE)
    for box in walls:
        fill(box, OCCUPIED)
    return OccupancyMap(cells, RESOLUTION, (-margin, -margin, 0.0))


def warehouse() -> OccupancyMap:
    """8 m x 6 m: three rows of two shelf blocks (2.4 m x 0.4 m), 1.1 m aisles between the rows, a 1.2 m
    cross aisle between the blocks, 1 m along the walls; a packing table by the door end."""
    shelves = [(x, y, x + 2.4, y + 0.4) for y in (1.25, 2.75, 4.25) for x in (1.0, 4.6)]
    table = [(7.3, 0.3, 7.7, 1.1)]
    return draw(8.0, 6.0, shelves + table)


def rooms() -> OccupancyMap:
    """8 m x 6 m: four rooms off a 1 m corridor across the middle, each entered by one 0.8 m door; a
    table in two of the rooms."""
    t = INNER
    corridor_low, corridor_high = 2.5, 3.5
    walls: list[Box] = [
        # the corridor's walls, each broken by two doors
        (0.0, corridor_low - t, 1.2, corridor_low), (2.0, corridor_low - t, 5.6, corridor_low),
        (6.4, corridor_low - t, 8.0, corridor_low),
        (0.0, corridor_high, 2.6, corridor_high + t), (3.4, corridor_high, 4.8, corridor_high + t),
        (5.6, corridor_high, 8.0, corridor_high + t),
        # the walls between the rooms, below and above the corridor
        (4.0 - t / 2, 0.0, 4.0 + t / 2, corridor_low - t), (4.0 - t / 2, corridor_high + t, 4.0 + t / 2, 6.0),
        # tables
        (1.2, 0.7, 2.2, 1.3), (5.8, 4.6, 6.8, 5.2),
    ]
    return draw(8.0, 6.0, walls)


def main() -> None:
    for name, build in (("warehouse", warehouse), ("rooms", rooms)):
        image = save_map(build(), MAPS / f"{name}.yaml")
        print(f"wrote {MAPS / name}.yaml and {image}")


if __name__ == "__main__":
    main()
