"""The FR5 scenes' objects, as MuJoCo primitives: plates, cylindrical bowls and cups, a bread
proxy, and the irrelevant household objects of the clutter pool.

Each object is a free body whose frame sits at the centre of its base (its lowest point when
upright), so "resting on a support" reads ``body z == support top``. Sizes and masses are
typical household ones (this package's choices): a plate of radius 9 cm, a bowl 12 cm across
and 4.5 cm tall, a cup 8 cm across and 9 cm tall, both open with 6 / 5 mm walls (16 / 12 flat
segments), and the **bread, a rigid proxy** of a bread roll: a 10 x 3.5 x 4 cm box of 40 g (the
real task's bread is soft; a rigid box of its size and mass stands in for it: a MuJoCo flex of
the same box costs about 3x a control step of the twin here, over the issue's 1.5x line, see
``benchmarks/fr5_soft_bread.py`` and ``reports/cpu/fr5_soft_bread.md``).

Example:
    >>> OBJECTS["bowl"].radius, OBJECTS["bowl"].height
    (0.06, 0.045)
    >>> "<freejoint" in object_xml("bowl", "bowl", (0.1, 0.2, 0.8, 1.0))
    True
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: collision classes: (contype, conaffinity). The arm touches objects only, the hand (gripper
#: body and fingers) objects and the table, objects everything but each other's arm class.
ARM_COLLISION = (2, 0)
HAND_COLLISION = (4, 0)
TABLE_COLLISION = (1, 1 | 4)
OBJECT_COLLISION = (1, 1 | 2 | 4)


@dataclass(frozen=True)
class ObjectShape:
    """One object kind: its shape (``kind``), outer radius or half extents, height, mass."""

    kind: str  # plate | vessel (open cylinder: bowl, cup) | box | cylinder | sphere | capsule
    radius: float  # m: outer radius (round things) or half the longest horizontal extent (boxes)
    height: float  # m
    mass: float  # kg
    wall: float = 0.0  # m: wall thickness of a vessel
    segments: int = 0  # flat wall segments of a vessel
    half: tuple[float, float, float] = (0.0, 0.0, 0.0)  # half extents of a box (x, y, z)


OBJECTS: dict[str, ObjectShape] = {
    "plate": ObjectShape("plate", radius=0.09, height=0.012, mass=0.30),
    "bowl": ObjectShape("vessel", radius=0.06, height=0.045, mass=0.10, wall=0.006, segments=16),
    "cup": ObjectShape("vessel", radius=0.04, height=0.09, mass=0.08, wall=0.005, segments=12),
    "bread": ObjectShape("box", radius=0.05, height=0.04, mass=0.04, half=(0.05, 0.0175, 0.02)),
}

#: the irrelevant objects of the clutter pool (household things: a can, a juice box, a ball,
#: a banana-like capsule, a toy block), parked off the table until a perturbation places them
CLUTTER: dict[str, ObjectShape] = {
    "can": ObjectShape("cylinder", radius=0.033, height=0.12, mass=0.15),
    "juice_box": ObjectShape("box", radius=0.035, height=0.10, mass=0.10, half=(0.035, 0.025, 0.05)),
    "ball": ObjectShape("sphere", radius=0.035, height=0.07, mass=0.06),
    "banana": ObjectShape("capsule", radius=0.078, height=0.036, mass=0.12),
    "block": ObjectShape("box", radius=0.025, height=0.05, mass=0.05, half=(0.025, 0.025, 0.025)),
}

_FRICTION = "1 0.005 0.0001"


def _geom(name: str, gtype: str, size, pos, rgba, mass: float, euler=None) -> str:
    contype, conaff = OBJECT_COLLISION
    rot = f' euler="{euler[0]:.6g} {euler[1]:.6g} {euler[2]:.6g}"' if euler is not None else ""
    return (f'<geom name="{name}" type="{gtype}" size="{" ".join(f"{s:.6g}" for s in size)}" '
            f'pos="{" ".join(f"{p:.6g}" for p in pos)}"{rot} rgba="{" ".join(f"{c:.4g}" for c in rgba)}" '
            f'mass="{mass:.6g}" contype="{contype}" conaffinity="{conaff}" friction="{_FRICTION}" condim="4"/>')


def shape_geoms(name: str, shape: ObjectShape, rgba) -> list[str]:
    """The geoms of one object (body frame at the centre of its base)."""
    k = shape.kind
    if k == "plate":
        return [_geom(f"{name}_g0", "cylinder", (shape.radius, shape.height / 2), (0, 0, shape.height / 2), rgba, shape.mass)]
    if k == "vessel":
        bottom = 0.006
        n = shape.segments
        wall_mass = 0.8 * shape.mass / n
        r_mid = shape.radius - shape.wall / 2
        half_chord = (shape.radius) * math.tan(math.pi / n) + 0.0005
        geoms = [_geom(f"{name}_g0", "cylinder", (shape.radius - shape.wall / 2, bottom / 2), (0, 0, bottom / 2), rgba, 0.2 * shape.mass)]
        for i in range(n):
            phi = 2 * math.pi * i / n
            geoms.append(_geom(f"{name}_g{i + 1}", "box", (shape.wall / 2, half_chord, shape.height / 2),
                               (r_mid * math.cos(phi), r_mid * math.sin(phi), shape.height / 2), rgba, wall_mass,
                               euler=(0, 0, phi)))
        return geoms
    if k == "box":
        return [_geom(f"{name}_g0", "box", shape.half, (0, 0, shape.half[2]), rgba, shape.mass)]
    if k == "cylinder":
        return [_geom(f"{name}_g0", "cylinder", (shape.radius, shape.height / 2), (0, 0, shape.height / 2), rgba, shape.mass)]
    if k == "sphere":
        return [_geom(f"{name}_g0", "sphere", (shape.radius,), (0, 0, shape.radius), rgba, shape.mass)]
    if k == "capsule":  # lying along x: radius = half length + capsule radius, height = 2 capsule radius
        r = shape.height / 2
        return [_geom(f"{name}_g0", "capsule", (r, shape.radius - r), (0, 0, r), rgba, shape.mass, euler=(0, math.pi / 2, 0))]
    raise ValueError(f"unknown object kind {k!r}; valid: plate, vessel, box, cylinder, sphere, capsule")


def object_xml(name: str, shape_name: str, rgba, pos=(0.0, 0.0, 0.0)) -> str:
    """A free body ``name`` of shape ``shape_name`` (one of :data:`OBJECTS` or :data:`CLUTTER`)."""
    shapes = {**OBJECTS, **CLUTTER}
    if shape_name not in shapes:
        raise ValueError(f"unknown object {shape_name!r}; valid: {', '.join(shapes)}")
    body = "".join(shape_geoms(name, shapes[shape_name], rgba))
    return (f'<body name="{name}" pos="{pos[0]:.6g} {pos[1]:.6g} {pos[2]:.6g}">'
            f'<freejoint name="{name}_joint"/>{body}</body>')


def footprint_radius(shape: ObjectShape) -> float:
    """Radius (m) of the disc that covers the object's footprint at any yaw."""
    if shape.kind == "box":
        return math.hypot(shape.half[0], shape.half[1])
    return shape.radius


__all__ = ["ARM_COLLISION", "CLUTTER", "HAND_COLLISION", "OBJECTS", "OBJECT_COLLISION", "ObjectShape",
           "TABLE_COLLISION", "footprint_radius", "object_xml", "shape_geoms"]
