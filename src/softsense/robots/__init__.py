"""Soft robots built from primitives: the paper's seven morphologies, grasp objects, and
user-defined robots.

`RobotBuilder` samples regions (shapes with actuator groups, fibers, materials, clamps) into
a `Robot`; `Robot.finalize()` places it in a simulation `Model`. `resolve_robot` builds the
robot a library name, a spec file or a mesh file names.
"""

from .builder import Material, Region, Robot, RobotBuilder
from .demo import crawler2d, periodic_actuation
from .library import ARMS, LEGGED, ROBOTS, make_robot
from .resolve import is_library_robot, resolve_robot, robot_fingerprint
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
    "is_library_robot",
    "load_robot_spec",
    "make_robot",
    "mesh_robot",
    "periodic_actuation",
    "resolve_robot",
    "robot_fingerprint",
    "robot_from_spec",
]
