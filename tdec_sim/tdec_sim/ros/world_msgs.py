"""The world's messages for viewers and robot software: markers, target poses, the map and the scans.

Messages only: what they show is ``tdec_sim.core``'s (the snapshot, the map, the cast). In the walls world,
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
from geometry_msgs.msg import Point, Pose, PoseArray
from nav_msgs.msg import OccupancyGrid
from sensor_msgs.msg import LaserScan
from visualization_msgs.msg import Marker, MarkerArray

from tdec_sim.core.maps import MapError, OccupancyMap
from tdec_sim.core.scan import Scanner
from tdec_sim.core.scenarios.base import WorldSnapshot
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


def occupancy_map(msg: OccupancyGrid) -> OccupancyMap:
    """The map an OccupancyGrid carries (its float32 resolution as it arrives); MapError if data and size disagree."""
    info = msg.info
    if len(msg.data) != info.width * info.height or not info.width * info.height:
        raise MapError(f"an OccupancyGrid of {info.width} x {info.height} cells carries {len(msg.data)} values")
    q = info.origin.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return OccupancyMap(np.asarray(msg.data, np.int8).reshape(info.height, info.width), info.resolution,
                        (info.origin.position.x, info.origin.position.y, yaw))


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


def target_poses(snap: WorldSnapshot, stamp: Time) -> PoseArray:
    """The targets T_1..T_M, in order, as poses in the world frame (identity orientation)."""
    msg = PoseArray()
    msg.header.stamp = stamp
    msg.header.frame_id = WORLD_FRAME
    for x, y in np.asarray(snap.target_positions, dtype=float):
        pose = Pose()
        pose.position.x, pose.position.y = float(x), float(y)
        pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


def world_markers(snap: WorldSnapshot, stamp: Time, headings: bool = False, rectangles: np.ndarray | None = None,
                  previous_boxes: int = 0) -> MarkerArray:
    """Robots (blue discs), targets (green discs) and the walls, frame `world`: the room's as a grey line strip,
    or with ``rectangles`` (the walls world) the map's as grey boxes (``previous_boxes``: how many the last array
    held, so boxes of a map that had more are deleted); with ``headings`` an arrow per robot along its heading."""
    markers = []
    for ns, positions, radius, rgb in (("robots", snap.robot_positions, snap.robot_radius, (0.2, 0.4, 1.0)),
                                       ("targets", snap.target_positions, snap.target_radius, (0.1, 0.8, 0.2))):
        for k, (x, y) in enumerate(np.asarray(positions, dtype=float)):
            m = Marker(ns=ns, id=k + 1, type=Marker.CYLINDER, action=Marker.ADD)
            m.header.frame_id = WORLD_FRAME
            m.header.stamp = stamp
            m.pose.position.x, m.pose.position.y = float(x), float(y)
            m.pose.orientation.w = 1.0
            m.scale.x = m.scale.y = 2.0 * radius
            m.scale.z = 0.05
            m.color.r, m.color.g, m.color.b = rgb
            m.color.a = 1.0
            markers.append(m)
    if rectangles is not None:  # the map's walls (its frame of boxes closes it)
        markers += wall_markers(rectangles, stamp, previous=previous_boxes)
    else:  # the room's walls at +-half_extent
        h = float(snap.half_extent)
        walls = Marker(ns="walls", id=0, type=Marker.LINE_STRIP, action=Marker.ADD)
        walls.header.frame_id = WORLD_FRAME
        walls.header.stamp = stamp
        walls.pose.orientation.w = 1.0
        walls.scale.x = 0.02
        walls.color.r = walls.color.g = walls.color.b = 0.6
        walls.color.a = 1.0
        walls.points = [Point(x=x, y=y) for x, y in ((-h, -h), (h, -h), (h, h), (-h, h), (-h, -h))]
        markers.append(walls)
    if headings:
        for k, ((x, y), yaw) in enumerate(zip(np.asarray(snap.robot_positions, dtype=float), snap.robot_headings,
                                              strict=True)):
            arrow = Marker(ns="headings", id=k + 1, type=Marker.ARROW, action=Marker.ADD)
            arrow.header.frame_id = WORLD_FRAME
            arrow.header.stamp = stamp
            arrow.pose.position.x, arrow.pose.position.y, arrow.pose.position.z = float(x), float(y), 0.06
            arrow.pose.orientation = yaw_quaternion(float(yaw))
            arrow.scale.x, arrow.scale.y, arrow.scale.z = 1.5 * snap.robot_radius, 0.04, 0.04
            arrow.color.r = arrow.color.g = arrow.color.b = arrow.color.a = 1.0
            markers.append(arrow)
    return MarkerArray(markers=markers)
