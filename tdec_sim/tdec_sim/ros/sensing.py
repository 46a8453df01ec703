"""The walls world's map and scans as robot software reads them: nav_msgs/OccupancyGrid, sensor_msgs/LaserScan.

``/map`` is what nav2's map_server publishes: the grid in the world frame, row 0 at the origin (the
``OccupancyMap``'s own order, so ``data`` is its cells as they are: 0 free, 100 occupied, -1 unknown),
latched. ``robot<N>/scan`` is what a TurtleBot's LDS driver publishes: ``K`` beams counter-clockwise
from ``angle_min``, in the robot's ``robot<N>/base_scan`` frame (at its centre), +inf where a beam met
nothing within ``range_max`` (REP 117). Messages only: the map and the cast are ``tdec_sim.core``'s.
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from nav_msgs.msg import OccupancyGrid
from sensor_msgs.msg import LaserScan
from visualization_msgs.msg import Marker

from tdec_sim.core.maps import OccupancyMap
from tdec_sim.core.scan import Scanner
from tdec_sim.ros.frames import base_scan, yaw_quaternion
from tdec_sim.ros.plumbing import WORLD_FRAME


def occupancy_grid(occupancy: OccupancyMap, stamp: Time) -> OccupancyGrid:
    """The map as map_server sends it, in the world frame."""
    msg = OccupancyGrid()
    msg.header.stamp = stamp
    msg.header.frame_id = WORLD_FRAME
    msg.info.map_load_time = stamp
    msg.info.resolution = float(occupancy.resolution)
    msg.info.width, msg.info.height = occupancy.width, occupancy.height
    x, y, yaw = occupancy.origin
    msg.info.origin.position.x, msg.info.origin.position.y = float(x), float(y)
    msg.info.origin.orientation = yaw_quaternion(float(yaw))
    msg.data = np.ascontiguousarray(occupancy.cells, dtype=np.int8).ravel().tolist()
    return msg


def laser_scan(robot_id: int, stamp: Time, ranges: np.ndarray, hit: np.ndarray, scanner: Scanner,
               scan_time: float) -> LaserScan:
    """One robot's scan, beams in its own frame; a beam that met nothing reads +inf."""
    msg = LaserScan()
    msg.header.stamp = stamp
    msg.header.frame_id = base_scan(robot_id)
    msg.angle_min, msg.angle_max = float(scanner.angle_min), float(scanner.angle_max)
    msg.angle_increment = float(scanner.angle_increment)
    msg.time_increment = 0.0  # every beam of a simulated scan is taken at once
    msg.scan_time = float(scan_time)
    msg.range_min, msg.range_max = 0.0, float(scanner.range_max)
    msg.ranges = np.where(hit, ranges, math.inf).astype(np.float32).tolist()
    return msg


def wall_markers(rectangles: np.ndarray, stamp: Time, previous: int = 0) -> list[Marker]:
    """One grey box per wall rectangle ([R, 4] x_min, y_min, x_max, y_max), and a DELETE for each box of a
    ``previous`` map beyond these (a map changed at run time may have fewer)."""
    markers = []
    for k, (x0, y0, x1, y1) in enumerate(np.asarray(rectangles, dtype=float)):
        m = Marker(ns="obstacles", id=k, type=Marker.CUBE, action=Marker.ADD)
        m.header.frame_id = WORLD_FRAME
        m.header.stamp = stamp
        m.pose.position = Point(x=(x0 + x1) / 2.0, y=(y0 + y1) / 2.0, z=0.15)
        m.pose.orientation.w = 1.0
        m.scale.x, m.scale.y, m.scale.z = x1 - x0, y1 - y0, 0.3
        m.color.r = m.color.g = m.color.b = 0.45
        m.color.a = 1.0
        markers.append(m)
    for k in range(len(rectangles), previous):
        gone = Marker(ns="obstacles", id=k, action=Marker.DELETE)
        gone.header.frame_id = WORLD_FRAME
        gone.header.stamp = stamp
        markers.append(gone)
    return markers
