"""Primitive objects of SARL-Bench and their object-centric features.

Every task object is a primitive (cube, ball, bar, plate, bin) with a colour from one shared
vocabulary, so the privileged state ``("observation", "objects")`` is the same kind of tensor in
every task: one row per object, ``[x, y, z, qw, qx, qy, qz, hx, hy, hz, colour_id, shape_id]``
(position and quaternion in the robot-root/world frame, half extents of the bounding box).
Scripted skills and the VLA read these rows; they never read task success predicates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
from transforms3d.euler import euler2quat

#: Colour vocabulary (name -> RGBA). The id of a colour is its index in this tuple.
COLOURS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.1, 0.1, 1.0),
    "green": (0.1, 0.7, 0.15, 1.0),
    "blue": (0.1, 0.25, 0.9, 1.0),
    "yellow": (0.95, 0.85, 0.1, 1.0),
    "purple": (0.55, 0.2, 0.75, 1.0),
    "orange": (1.0, 0.5, 0.05, 1.0),
    "gray": (0.5, 0.5, 0.5, 1.0),
    "white": (0.92, 0.92, 0.92, 1.0),
    "brown": (0.45, 0.28, 0.12, 1.0),
}
COLOUR_NAMES: tuple[str, ...] = tuple(COLOURS)

#: Shape vocabulary. "bar" is an elongated box (SARL-Bench calls one "hammer" in an instruction).
SHAPES: tuple[str, ...] = ("cube", "ball", "bar", "plate", "bin")
#: Shapes the gripper can pick up; plates and bins are fixed (kinematic) receptacles.
MOVABLE_SHAPES = frozenset({"cube", "ball", "bar"})

#: Number of features per object row.
OBJECT_FEATURES = 12
POS, QUAT, HALF, COLOUR, SHAPE = slice(0, 3), slice(3, 7), slice(7, 10), 10, 11

PLATE_HALF_THICKNESS = 0.004
BIN_WALL = 0.005
BIN_WALL_HEIGHT = 0.035


@dataclass(frozen=True)
class ObjectSpec:
    """A named primitive in a task scene.

    ``half_size`` is the half extent of the object's bounding box: (h, h, h) for a cube,
    (r, r, r) for a ball, (l, w, w) for a bar, (r, r, t) for a plate, outer (a, a, wall_height/2)
    for a bin.
    """

    name: str
    shape: str
    colour: str
    half_size: tuple[float, float, float]

    def __post_init__(self):
        if self.shape not in SHAPES:
            raise ValueError(f"unknown shape {self.shape!r}; known: {SHAPES}")
        if self.colour not in COLOURS:
            raise ValueError(f"unknown colour {self.colour!r}; known: {COLOUR_NAMES}")

    @property
    def movable(self) -> bool:
        return self.shape in MOVABLE_SHAPES

    @property
    def colour_id(self) -> int:
        return COLOUR_NAMES.index(self.colour)

    @property
    def shape_id(self) -> int:
        return SHAPES.index(self.shape)

    @property
    def footprint(self) -> float:
        """Radius of a disc that covers the object on the table (for collision-free layouts)."""
        return float(np.hypot(self.half_size[0], self.half_size[1]))

    @property
    def rest_z(self) -> float:
        """Height of the object's centre when it rests on the table (table top at z=0)."""
        return float(self.half_size[2])


def cube(colour: str, half: float = 0.02, name: str | None = None) -> ObjectSpec:
    return ObjectSpec(name or f"{colour}_cube", "cube", colour, (half, half, half))


def ball(colour: str, radius: float = 0.02, name: str | None = None) -> ObjectSpec:
    return ObjectSpec(name or f"{colour}_ball", "ball", colour, (radius, radius, radius))


def bar(colour: str, half_length: float = 0.07, half_width: float = 0.015, name: str | None = None):
    return ObjectSpec(name or f"{colour}_bar", "bar", colour, (half_length, half_width, half_width))


def plate(colour: str, radius: float = 0.06, name: str | None = None) -> ObjectSpec:
    return ObjectSpec(name or f"{colour}_plate", "plate", colour, (radius, radius, PLATE_HALF_THICKNESS))


def bin_(colour: str = "brown", inner_half: float = 0.075, name: str | None = None) -> ObjectSpec:
    outer = inner_half + BIN_WALL
    return ObjectSpec(name or f"{colour}_bin", "bin", colour, (outer, outer, BIN_WALL_HEIGHT / 2))


def build_object(scene, spec: ObjectSpec):
    """Build the ManiSkill actor for ``spec``: dynamic for movable shapes, kinematic otherwise."""
    material = sapien.render.RenderMaterial(base_color=list(COLOURS[spec.colour]))
    builder = scene.create_actor_builder()
    hx, hy, hz = spec.half_size
    if spec.shape in ("cube", "bar"):
        builder.add_box_collision(half_size=[hx, hy, hz])
        builder.add_box_visual(half_size=[hx, hy, hz], material=material)
    elif spec.shape == "ball":
        builder.add_sphere_collision(radius=hx)
        builder.add_sphere_visual(radius=hx, material=material)
    elif spec.shape == "plate":
        # SAPIEN cylinders lie along x; turn them upright into a disc.
        upright = sapien.Pose(q=euler2quat(0, np.pi / 2, 0))
        builder.add_cylinder_collision(pose=upright, radius=hx, half_length=hz)
        builder.add_cylinder_visual(pose=upright, radius=hx, half_length=hz, material=material)
    elif spec.shape == "bin":
        t = BIN_WALL / 2
        floor = [hx, hy, t]
        builder.add_box_collision(pose=sapien.Pose([0, 0, -hz + t]), half_size=floor)
        builder.add_box_visual(pose=sapien.Pose([0, 0, -hz + t]), half_size=floor, material=material)
        for sx, sy, half in (
            (1, 0, [t, hy, hz]), (-1, 0, [t, hy, hz]), (0, 1, [hx, t, hz]), (0, -1, [hx, t, hz])
        ):
            pose = sapien.Pose([sx * (hx - t), sy * (hy - t), 0])
            builder.add_box_collision(pose=pose, half_size=half)
            builder.add_box_visual(pose=pose, half_size=half, material=material)
    builder.initial_pose = sapien.Pose(p=[0, 0, 1.0 + 0.1 * spec.colour_id])
    if spec.movable:
        actor = builder.build(name=spec.name)
    else:
        actor = builder.build_kinematic(name=spec.name)
    return actor


def bin_inner_half(spec: ObjectSpec) -> float:
    return spec.half_size[0] - BIN_WALL
