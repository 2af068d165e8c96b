"""What the robot knows of its surroundings, as the planner's collision geometry: the table from
the map (its top at the perceived height), each perceived cup and its handle, and the floor."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from control.perception import CupEstimate


def known_obstacles(table_front_x_m: float, table_size_m, table_top_z_m: float,
               cups: list[CupEstimate | None]) -> list[tuple[coal.CollisionGeometry, pin.SE3, str]]:
    """(Coal geometry, world placement, role) of what the robot knows: the table (top and legs,
    from the map), per perceived cup a cylinder and its handle, and the floor (last)."""
    obstacles: list[tuple[coal.CollisionGeometry, pin.SE3, str]] = []
    depth, width = table_size_m
    cx = table_front_x_m + depth / 2
    level = np.eye(3)
    obstacles.append((coal.Box(depth, width, 0.04), pin.SE3(level, np.array([cx, 0.0, table_top_z_m - 0.02])), "table"))
    leg_h = (table_top_z_m - 0.04) / 2
    for sx in (-1, 1):  # the table's legs (same layout as sim.scene)
        for sy in (-1, 1):
            at = np.array([cx + sx * (depth / 2 - 0.04), sy * (width / 2 - 0.04), leg_h])
            obstacles.append((coal.Box(0.04, 0.04, 2 * leg_h), pin.SE3(level, at), "table"))
    for est in cups:
        if est is None:
            continue
        h = est.height_m
        obstacles.append((coal.Cylinder(est.radius_m + 0.005, h),
                          pin.SE3(level, np.array([*est.position_m[:2], est.position_m[2] + h / 2])), f"cup{est.index}"))
        # the handle: a box from the wall to the perceived outer arc (a ring of boxes
        # around the body when no handle was seen, since it may hide behind the cup)
        yaws = [est.handle_yaw_rad] if est.has_handle else list(np.linspace(-np.pi, np.pi, 8, endpoint=False))
        for yaw in yaws:
            reach = 0.035
            u = np.array([np.cos(yaw), np.sin(yaw), 0.0])
            pos = est.position_m + u * (est.radius_m + reach / 2) + np.array([0, 0, 0.55 * h])
            obstacles.append((coal.Box(reach, 0.024, 0.07), pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, yaw), pos),
                              f"cup{est.index}"))
    obstacles.append((coal.Box(6.0, 6.0, 0.02), pin.SE3(level, np.array([0.0, 0.0, -0.01])), "floor"))
    return obstacles
