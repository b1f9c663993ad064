"""Object sets for in-hand recognition, ambiguous by design (Browatzki et al., Sec. VI).

Every object is a list of coloured box panels in its own frame (metres; z is the object's
"up": the cup's opening, the box's lid). Nothing here touches pybullet; `robots.inhand`
builds the bodies.

- `boxes`: 12 boxes of one size, light grey, each with three coloured sides from a shared
  palette of four colours: its lid (+z) and two adjacent sides. The box sits in the hand
  turned 70 degrees about z, so that the two coloured sides face azimuth 70 and 340 while the
  grey sides face 160 and 250. From the reachable region of the view sphere (elevation 0-90,
  azimuth 140-270 in the hand frame) the lid is always in sight, but one coloured side only
  near azimuth 140-165 and the other only near 245-270, never both at once. Four boxes share
  each lid colour, and within such a group every side colour is on two boxes: one coloured
  side in view leaves two candidates, and a box is identified only by views at both edges of
  the region, related by the motion between them. (A faithful copy of the paper's boxes,
  with colours on the sides facing the camera, showed two or three colours in every view
  and was recognised from one view.)
- `cups`: 6 identical brown cups (an open cylinder of thin panels with a bottom), five with
  a coloured tape mark at one place: two inside (on the bottom, on the inner wall), three
  outside at azimuths that are in sight only near the edges of the reachable region; one
  unmarked, recognisable only by rejecting the others.

Further sets are files (`nudge.object-set/1`, `robots.object_set_file`): `object_set` takes
a path ending in .json. `robots/object_sets/` holds two, ambiguous by design: `tins.json`,
the set the recognition settings are chosen on, and `blocks.json`, never used to choose
anything.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from robots.scene import Model

RGB = tuple[float, float, float]

GREY: RGB = (0.80, 0.80, 0.78)
BROWN: RGB = (0.52, 0.33, 0.18)
PALETTE: dict[str, RGB] = {
    "red": (0.85, 0.12, 0.10),
    "green": (0.10, 0.65, 0.20),
    "blue": (0.12, 0.25, 0.85),
    "yellow": (0.95, 0.80, 0.10),
}
TAPE: dict[str, RGB] = {**PALETTE, "magenta": (0.85, 0.15, 0.75)}


@dataclass(frozen=True)
class Panel:
    """A piece of an object: centre (3,) and half extents (3,) in metres, a rotation about
    the object's z axis (radians), its colour (RGB in [0, 1]) and shape: "box", or
    "cylinder" about z (radius half_extents[0], half height half_extents[2])."""

    centre: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    yaw: float
    rgb: RGB
    shape: str = "box"


@dataclass(frozen=True)
class ObjectSpec:
    """A recognition object: its name, panels, and what makes it different (for reports).

    model: instead of panels, a user's URDF or mesh (`robots.scene.Model`: file, scale,
    texture, bounding box), held with its bounding box's centre at the object's origin.
    digest: for objects read from a set file (`robots.object_set_file`), the SHA-256 of the
    object's entry and the files it uses; learned libraries are cached under it."""

    name: str
    panels: tuple[Panel, ...]
    mark: str
    model: Model | None = None
    digest: str = ""

    def cache_key(self) -> str:
        """What a learned library of this object depends on: its digest, or for a built-in
        object its panels (written as before models existed, so built-in caches stay)."""
        if self.digest:
            return self.digest
        return f"ObjectSpec(name={self.name!r}, panels={self.panels!r}, mark={self.mark!r})"


BOX_HALF = (0.035, 0.030, 0.045)
_FACE = 0.0004  # coloured panel thickness (half), metres

BOX_YAW_DEG = 70.0

#: (lid, {side at azimuth 70}, {side at azimuth 340}) per group: four boxes per lid colour,
#: every side colour on two of them, so that one side in view leaves two candidates and a box
#: is identified only by seeing both sides (from opposite edges of the region).
_BOX_GROUPS = (
    ("red", ("green", "blue"), ("yellow", "green")),
    ("green", ("red", "yellow"), ("blue", "red")),
    ("blue", ("yellow", "red"), ("green", "yellow")),
)
BOX_COLOURS: tuple[tuple[str, str, str], ...] = tuple(
    (lid, a, b) for lid, sides_a, sides_b in _BOX_GROUPS for a in sides_a for b in sides_b)


def _yawed(p: Panel, yaw: float) -> Panel:
    c, s_ = np.cos(yaw), np.sin(yaw)
    x, y, z = p.centre
    return Panel((c * x - s_ * y, s_ * x + c * y, z), p.half_extents, p.yaw + yaw, p.rgb)


def box(name: str, colours: tuple[str, str, str], half: tuple[float, float, float] = BOX_HALF,
        yaw_deg: float = BOX_YAW_DEG) -> ObjectSpec:
    """A grey box with a coloured lid (+z) and two coloured adjacent sides (its +x and -y,
    which face azimuth yaw and yaw - 90 once the box is turned by yaw about z)."""
    hx, hy, hz = half
    t = _FACE
    lid, sa, sb = (PALETTE[c] for c in colours)
    # Coloured panels are thin skins (0.8 mm, under a pixel) set 1 mm back from the box's
    # edges, so that their own edges never show as coloured slivers on the grey sides.
    e = 0.001
    panels = [
        Panel((0.0, 0.0, 0.0), (hx, hy, hz), 0.0, GREY),
        Panel((0.0, 0.0, hz + t), (hx - e, hy - e, t), 0.0, lid),
        Panel((hx + t, 0.0, 0.0), (t, hy - e, hz - e), 0.0, sa),
        Panel((0.0, -hy - t, 0.0), (hx - e, t, hz - e), 0.0, sb),
    ]
    yaw = np.radians(yaw_deg)
    return ObjectSpec(name, tuple(_yawed(p, yaw) for p in panels),
                      f"lid {colours[0]}, side at {yaw_deg:g} {colours[1]}, "
                      f"side at {(yaw_deg - 90) % 360:g} {colours[2]}")


def boxes() -> list[ObjectSpec]:
    """The 12-box set."""
    return [box(f"box-{'-'.join(c)}", c) for c in BOX_COLOURS]


CUP_RADIUS = 0.034
CUP_HEIGHT = 0.075
CUP_WALL = 0.0025
CUP_SEGMENTS = 18


def _cup_body() -> list[Panel]:
    """An open cylinder of thin wall panels around z, with a bottom; the opening is at +z."""
    seg = 2 * np.pi / CUP_SEGMENTS
    half_w = CUP_RADIUS * np.tan(seg / 2) + 0.0008  # overlap a little: no cracks
    panels = []
    for i in range(CUP_SEGMENTS):
        a = i * seg
        panels.append(Panel((CUP_RADIUS * np.cos(a), CUP_RADIUS * np.sin(a), 0.0),
                            (CUP_WALL, half_w, CUP_HEIGHT / 2), float(a), BROWN))
    r = CUP_RADIUS + 0.5 * CUP_WALL
    panels.append(Panel((0.0, 0.0, -CUP_HEIGHT / 2 + CUP_WALL), (r, r, CUP_WALL), 0.0, BROWN, "cylinder"))
    return panels


def _tape_outside(az_deg: float, z: float, rgb: RGB, width: float = 0.008, height: float = 0.010) -> Panel:
    a = np.radians(az_deg)
    r = CUP_RADIUS + CUP_WALL + 0.0012
    return Panel((r * np.cos(a), r * np.sin(a), z), (0.0008, width, height), float(a), rgb)


def _tape_inside_wall(az_deg: float, z: float, rgb: RGB) -> Panel:
    a = np.radians(az_deg)
    r = CUP_RADIUS - CUP_WALL - 0.0012
    return Panel((r * np.cos(a), r * np.sin(a), z), (0.0008, 0.008, 0.009), float(a), rgb)


def cups() -> list[ObjectSpec]:
    """The 6-cup set: one unmarked, five with one tape mark each."""
    body = _cup_body()
    bottom_z = -CUP_HEIGHT / 2 + 2 * CUP_WALL + 0.0012
    marks = {
        "cup-plain": (None, "no mark"),
        "cup-red-side": (_tape_outside(75.0, 0.010, TAPE["red"]), "red tape outside, azimuth 75"),
        "cup-blue-low": (_tape_outside(335.0, -0.020, TAPE["blue"]), "blue tape outside low, azimuth 335"),
        "cup-yellow-rim": (_tape_outside(300.0, 0.022, TAPE["yellow"], height=0.007), "yellow tape outside by the rim, azimuth 300"),
        "cup-green-bottom": (Panel((0.010, -0.008, bottom_z), (0.008, 0.008, 0.0008), 0.3, TAPE["green"]),
                             "green tape inside on the bottom"),
        "cup-magenta-inner": (_tape_inside_wall(320.0, -0.012, TAPE["magenta"]),
                              "magenta tape low inside on the wall, azimuth 320"),
    }
    out = []
    for name, (panel, what) in marks.items():
        panels = tuple(body) + ((panel,) if panel is not None else ())
        out.append(ObjectSpec(name, panels, what))
    return out


SETS = {"boxes": boxes, "cups": cups}


def object_set(name: str) -> list[ObjectSpec]:
    """The named set ("boxes" or "cups") or the objects of a set file (a path ending in
    .json, `robots.object_set_file`); ValueError naming the set, or the file's field."""
    from robots.object_set_file import is_object_set_file, load_object_set

    if is_object_set_file(name):
        return list(load_object_set(name).objects)
    if name not in SETS:
        raise ValueError(f"unknown object set {name!r} (choose from {', '.join(SETS)}, or a "
                         "set file: nudge.object-set/1, .json)")
    return SETS[name]()


def set_label(name: str) -> str:
    """The name a set's libraries are cached under: a built-in set's name, or a set file's
    `name` field (its digest tells versions apart)."""
    from robots.object_set_file import is_object_set_file, load_object_set

    if is_object_set_file(name):
        return load_object_set(name).name
    return Path(name).name
