"""Seeded tabletop scenes: objects in touching clusters, some out of reach, operator moves.

Task description: a cluster of catalogue objects placed so that each touches at least one
other (pushes cause co-movement), optionally further objects beyond the arm's reach, and
optionally scripted operator moves (an object put elsewhere by hand, not a push: the paper's
Sec. IV-C). Randomisations: which objects, their order, yaw, the side each is attached on.
Everything is drawn from the `rng` passed in, so the same seed gives the same scene.

This module is pure (numpy/scipy); `robots.sim` builds the scene in pybullet.
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree

from robots.catalogue import CATALOGUE, ObjectSpec, spec

#: The scenes `nudge serve --scene NAME` and the benchmarks know.
SCENES = ("cluster4", "cluster3_far2", "cluster3_isolated1", "cluster5")


@dataclass(frozen=True)
class Model:
    """A user's model (`robots.scene_file`): a URDF (one object, whatever its links) or a
    mesh (OBJ/STL) with its mass.

    kind "urdf" or "mesh"; path absolute; scale; texture "auto", "none" or an image path;
    mass kg (mesh only); box: (length, width, height, dx, dy, z_bottom) metres, its bounding
    box at yaw 0 with the body's origin at 0: extents, the box centre's offset from the
    origin in the table plane and the bottom's height (`robots.model_bounds`)."""

    kind: str
    path: str
    scale: float = 1.0
    texture: str = "auto"
    mass: float = 0.0
    box: tuple[float, ...] = ()


@dataclass(frozen=True)
class Placement:
    """One object on the table: its name (a catalogue name, or a model's), (x, y) of its
    footprint's centre in the robot frame (metres), yaw about z (radians), and for a user's
    model its `Model`."""

    name: str
    x: float
    y: float
    yaw: float
    model: Model | None = None

    def shape(self) -> ObjectSpec:
        """The object's catalogue entry, or for a model a box of its bounding box (for
        footprints; the hue of its seeded print comes from its name)."""
        if self.model is None:
            return spec(self.name)
        length, width, height = self.model.box[:3]
        hue = (zlib.crc32(self.name.encode()) % 1000) / 1000.0
        return ObjectSpec(self.name, "box", (length, width, height), max(self.model.mass, 0.01), hue)

    def to_dict(self) -> dict:
        d = {"name": self.name, "x": self.x, "y": self.y, "yaw": self.yaw}
        if self.model is not None:
            d["model"] = asdict(self.model)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Placement:
        m = d.get("model")
        model = None if m is None else Model(str(m["kind"]), str(m["path"]), float(m["scale"]),
                                             str(m["texture"]), float(m["mass"]),
                                             tuple(float(v) for v in m["box"]))
        return cls(str(d["name"]), float(d["x"]), float(d["y"]), float(d["yaw"]), model)


@dataclass(frozen=True)
class OperatorMove:
    """The operator puts object `index` (into `SceneSpec.objects`) at (x, y, yaw) by hand."""

    index: int
    x: float
    y: float
    yaw: float


@dataclass(frozen=True)
class SceneSpec:
    """A scene: the placements and the scripted operator moves, with the name and seed."""

    name: str
    seed: int
    objects: tuple[Placement, ...]
    operator_moves: tuple[OperatorMove, ...] = ()

    def to_dict(self) -> dict:
        return {
            "name": self.name, "seed": self.seed,
            "objects": [p.to_dict() for p in self.objects],
            "operator_moves": [vars(m) for m in self.operator_moves],
        }

    @classmethod
    def from_dict(cls, d: dict) -> SceneSpec:
        return cls(
            str(d["name"]), int(d["seed"]),
            tuple(Placement.from_dict(p) for p in d["objects"]),
            tuple(OperatorMove(int(m["index"]), float(m["x"]), float(m["y"]), float(m["yaw"]))
                  for m in d.get("operator_moves", [])),
        )


def footprint_points(obj: ObjectSpec, x: float, y: float, yaw: float,
                     step: float = 0.005) -> np.ndarray:
    """(M, 2) points filling the object's footprint on the table (robot frame, metres)."""
    length, width = obj.footprint
    if obj.kind in ("cylinder", "sphere"):
        r = obj.size[0]
        g = np.arange(-r, r + 1e-9, step)
        gx, gy = np.meshgrid(g, g)
        pts = np.c_[gx.ravel(), gy.ravel()]
        pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= r]
    else:
        gx, gy = np.meshgrid(np.arange(-length / 2, length / 2 + 1e-9, step),
                             np.arange(-width / 2, width / 2 + 1e-9, step))
        pts = np.c_[gx.ravel(), gy.ravel()]
    c, s = np.cos(yaw), np.sin(yaw)
    return pts @ np.array([[c, s], [-s, c]]) + np.array([x, y])


def _attach(obj: ObjectSpec, placed: list[tuple[ObjectSpec, Placement]], rng: np.random.Generator,
            gap: float, centre: np.ndarray) -> Placement:
    """Place `obj` touching a random placed object, sliding it in until `gap` separates."""
    occupied = np.vstack([footprint_points(o, p.x, p.y, p.yaw) for o, p in placed])
    tree = cKDTree(occupied)
    for _ in range(50):
        anchor = placed[int(rng.integers(len(placed)))][1]
        ang = rng.uniform(0, 2 * np.pi)
        yaw = float(rng.uniform(-np.pi, np.pi))
        d = np.array([np.cos(ang), np.sin(ang)])
        # Keep the cluster compact around its centre so that all of it stays in view.
        if np.dot(np.array([anchor.x, anchor.y]) - centre, d) > 0.08:
            continue

        base = np.array([anchor.x, anchor.y])

        def clearance(t: float, base: np.ndarray = base, d: np.ndarray = d,
                      yaw: float = yaw) -> float:
            q = base + t * d
            return float(tree.query(footprint_points(obj, q[0], q[1], yaw))[0].min())

        hi = 0.6
        if clearance(hi) < gap:
            continue
        lo = 0.0
        for _ in range(25):
            mid = 0.5 * (lo + hi)
            if clearance(mid) < gap:
                lo = mid
            else:
                hi = mid
        q = np.array([anchor.x, anchor.y]) + hi * d
        return Placement(obj.name, float(q[0]), float(q[1]), yaw)
    raise RuntimeError("could not attach object")  # practically unreachable


def cluster(objs: list[ObjectSpec], centre: np.ndarray, rng: np.random.Generator,
            gap: float = 0.003) -> list[Placement]:
    """Place objects in one touching cluster around `centre` (x, y metres)."""
    placed: list[tuple[ObjectSpec, Placement]] = []
    for k, obj in enumerate(objs):
        if k == 0:
            p = Placement(obj.name, float(centre[0]), float(centre[1]),
                          float(rng.uniform(-np.pi, np.pi)))
        else:
            p = _attach(obj, placed, rng, gap, centre)
        placed.append((obj, p))
    return [p for _, p in placed]


def generate_scene(name: str, seed: int, *, objects: list[str] | None = None) -> SceneSpec:
    """Build the named scene from the seed.

    Scenes:
        cluster4: four objects in one touching cluster (the paper's Sec. IV-B).
        cluster5: five objects in one touching cluster.
        cluster3_far2: three in a cluster, two out of reach on the far side of the table; two
            operator moves bring them next to the cluster (Sec. IV-C).
        cluster3_isolated1: a cluster of three and one isolated object (Fig. 16).

    `objects` picks the catalogue names instead of drawing them. ValueError for an unknown
    scene or object.
    """
    if name not in SCENES:
        raise ValueError(f"unknown scene {name!r}; known: {', '.join(SCENES)}")
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    n_total = {"cluster4": 4, "cluster5": 5, "cluster3_far2": 5, "cluster3_isolated1": 4}[name]
    if objects is not None:
        if len(objects) != n_total:
            raise ValueError(f"scene {name} needs {n_total} objects, got {len(objects)}")
        objs = [spec(o) for o in objects]
    else:
        idx = rng.choice(len(CATALOGUE), size=n_total, replace=False)
        objs = [CATALOGUE[int(i)] for i in idx]
    centre = np.array([0.58, 0.0]) + rng.uniform(-0.02, 0.02, 2)
    moves: list[OperatorMove] = []
    if name in ("cluster4", "cluster5"):
        placements = cluster(objs, centre, rng)
    elif name == "cluster3_isolated1":
        placements = cluster(objs[:3], centre + np.array([0.0, 0.07]), rng)
        side = -0.22
        placements.append(Placement(objs[3].name, float(centre[0]), side,
                                    float(rng.uniform(-np.pi, np.pi))))
    else:
        placements = cluster(objs[:3], centre, rng)
        for k, y in enumerate((-0.25, 0.25)):
            placements.append(Placement(objs[3 + k].name, 0.98, y,
                                        float(rng.uniform(-np.pi, np.pi))))
        # The operator later puts each far object beside the cluster.
        placed = [(spec(p.name), p) for p in placements[:3]]
        for k in range(2):
            o = objs[3 + k]
            p = _attach(o, placed, rng, 0.01, centre)
            placed.append((o, p))
            moves.append(OperatorMove(3 + k, p.x, p.y, p.yaw))
    return SceneSpec(name, int(seed), tuple(placements), tuple(moves))
