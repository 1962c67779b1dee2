"""Soft robots built from primitives: the paper's seven morphologies, grasp objects, and
user-defined robots.

`RobotBuilder` samples regions (shapes with actuator groups, fibers, materials, clamps) into
a `Robot`; `Robot.finalize()` places it in a simulation `Model`.
"""

from .builder import Material, Region, Robot, RobotBuilder
from .demo import crawler2d, periodic_actuation
from .library import ARMS, LEGGED, ROBOTS, make_robot
from .shapes import Ball, Box, Polygon, Rotated, Shape, TriangleMesh, Union
from .spec import RobotSpecError, load_robot_spec, mesh_robot, robot_from_spec

__all__ = [
    "ARMS",
    "LEGGED",
    "ROBOTS",
    "Ball",
    "Box",
    "Material",
    "Polygon",
    "Region",
    "Robot",
    "RobotBuilder",
    "RobotSpecError",
    "Rotated",
    "Shape",
    "TriangleMesh",
    "Union",
    "crawler2d",
    "load_robot_spec",
    "make_robot",
    "mesh_robot",
    "periodic_actuation",
    "robot_from_spec",
]
