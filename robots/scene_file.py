"""Scene files (`nudge.scene/1`): the user's own objects on the table.

```json
{"format": "nudge.scene/1", "name": "my-table",
 "objects": [{"catalogue": "mug", "x": 0.52, "y": 0.03, "yaw": 0.4},
             {"urdf": "duck_vhacd.urdf", "x": 0.58, "y": -0.02, "yaw": 1.1, "scale": 1.0,
              "texture": "auto"}],
 "cluster": null,
 "operator_moves": []}
```

- An object is a catalogue entry (`catalogue`), a URDF (`urdf`; one object however many links
  it has) or a mesh (`mesh`: OBJ or STL, with `mass` in kg). Files are resolved relative to
  the scene file, then in `pybullet_data`. `scale` (default 1) scales the model; `texture` is
  "auto" (a seeded print, as the catalogue's; on models that carry texture coordinates),
  "none" (as the model comes) or a path to an image.
- `x`, `y` (metres, robot frame) are the centre of the object's footprint (its bounding box
  on the table), `yaw` radians about z; the object rests on the table.
- `cluster`: `{"centre": [x, y], "touching": true, "seed": N, "objects": [...]}` places its
  objects (no `x`, `y`, `yaw`) touching one another around the centre, as the built-in
  scenes do, from the seed, with footprints from the bodies' bounding boxes.
- `operator_moves`: `[{"object": i, "x", "y", "yaw"}]`, the object (index over `objects`
  then the cluster's) put there by hand at each rescan (Sec. IV-C).

A bad file is refused with one error naming the field (`objects[1].urdf: ...`): an unknown
catalogue object, a missing file, overlapping placements, an object off the table, or out of
the arm's reach with no operator move bringing it in.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from robots.catalogue import CATALOGUE, spec
from robots.config import RobotConfig
from robots.scene import Model, OperatorMove, Placement, SceneSpec, cluster, footprint_points

FORMAT = "nudge.scene/1"
#: footprints closer than this overlap (metres): touching objects are a few millimetres apart
OVERLAP_M = 0.001
#: a footprint point this far inside another footprint is an overlap (metres): the
#: footprints are sampled on a 5 mm grid (`robots.scene.footprint_points`), as the built-in
#: scenes' cluster builder uses them
INSIDE_M = 0.005
_OBJECT_KEYS = {"catalogue", "urdf", "mesh", "x", "y", "yaw", "scale", "texture", "mass"}


class SceneFileError(ValueError):
    """A scene file that cannot be used; the message names the field at fault."""


def _pybullet_data() -> Path | None:
    try:
        import pybullet_data

        return Path(pybullet_data.getDataPath())
    except ImportError:
        return None


def resolve_model(ref: str, base_dir: Path | None) -> Path:
    """A model or image file: relative to the scene file's folder, then in pybullet_data."""
    p = Path(ref).expanduser()
    if p.is_absolute():
        if p.is_file():
            return p
        raise FileNotFoundError(ref)
    for folder in (base_dir, _pybullet_data()):
        if folder is not None and (folder / p).is_file():
            return (folder / p).resolve()
    raise FileNotFoundError(ref)


def model_file(ref: str, kind: str, where: str, base_dir: Path | None,
               error: type[ValueError], beside: str) -> Path:
    """The file of a `urdf` or `mesh` entry (`resolve_model`), of the right type; `error`
    (naming the field `where`.`kind`) otherwise. `beside`: what the file was looked beside."""
    try:
        path = resolve_model(ref, base_dir)
    except FileNotFoundError:
        raise error(f"{where}.{kind}: no such file {ref!r} (looked beside the {beside} and in "
                    "pybullet_data)") from None
    if kind == "mesh" and path.suffix.lower() not in (".obj", ".stl"):
        raise error(f"{where}.mesh must be an OBJ or STL file, got {path.name}")
    if kind == "urdf" and path.suffix.lower() != ".urdf":
        raise error(f"{where}.urdf must be a .urdf file, got {path.name}")
    return path


def _number(obj: dict[str, Any], key: str, where: str, default: float | None = None,
            lo: float = -np.inf, hi: float = np.inf) -> float:
    v = obj.get(key, default)
    if v is None or isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise SceneFileError(f"{where}.{key} must be a finite number")
    if not lo <= float(v) <= hi:
        raise SceneFileError(f"{where}.{key} must be in {lo:g}..{hi:g}, got {v}")
    return float(v)


def _placement(o: Any, where: str, base_dir: Path | None, placed: bool) -> Placement:
    if not isinstance(o, dict):
        raise SceneFileError(f"{where} must be an object")
    unknown = set(o) - _OBJECT_KEYS
    if unknown:
        raise SceneFileError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
    kinds = [k for k in ("catalogue", "urdf", "mesh") if k in o]
    if len(kinds) != 1:
        raise SceneFileError(f"{where} needs exactly one of catalogue, urdf, mesh")
    kind = kinds[0]
    if placed:
        x, y = _number(o, "x", where), _number(o, "y", where)
        yaw = _number(o, "yaw", where, 0.0)
    else:
        if "x" in o or "y" in o:
            raise SceneFileError(f"{where}: a cluster's objects are placed by the scene builder "
                                 "(no x, y)")
        x = y = yaw = 0.0
    ref = o[kind]
    if not isinstance(ref, str) or not ref:
        raise SceneFileError(f"{where}.{kind} must be a name")
    if kind == "catalogue":
        if {"scale", "texture", "mass"} & set(o):
            raise SceneFileError(f"{where}: catalogue objects take no scale, texture or mass")
        try:
            spec(ref)
        except ValueError as exc:
            raise SceneFileError(f"{where}.catalogue: {exc}") from None
        return Placement(ref, x, y, yaw)
    path = model_file(ref, kind, where, base_dir, SceneFileError, "scene file")
    scale = _number(o, "scale", where, 1.0, 1e-4, 100.0)
    mass = _number(o, "mass", where, 0.2, 1e-3, 50.0) if kind == "mesh" else 0.0
    if kind == "urdf" and "mass" in o:
        raise SceneFileError(f"{where}: a URDF's mass is its own (no mass)")
    texture = o.get("texture", "auto")
    if not isinstance(texture, str) or not texture:
        raise SceneFileError(f"{where}.texture must be auto, none or an image path")
    if texture not in ("auto", "none"):
        try:
            texture = str(resolve_model(texture, base_dir))
        except FileNotFoundError:
            raise SceneFileError(f"{where}.texture: no such image {texture!r}") from None
    # one name per placement, from the file's own words (not where the file lies, so the same
    # scene gets the same prints on any machine): two copies of a model get prints of their own
    name = f"{path.stem}-{hashlib.sha1(f'{ref}#{where}'.encode()).hexdigest()[:6]}"
    model = Model(kind, str(path), scale, texture, mass)
    try:
        from robots.model_bounds import model_box

        box = model_box(model)
    except (RuntimeError, ValueError) as exc:
        raise SceneFileError(f"{where}.{kind}: {path.name} cannot be loaded: {exc}") from None
    return Placement(name, x, y, yaw, replace(model, box=box))


def parse_scene(obj: Any, base_dir: Path | None = None, config: RobotConfig | None = None) -> SceneSpec:
    """The `SceneSpec` of a `nudge.scene/1` document; SceneFileError naming the field."""
    if not isinstance(obj, dict):
        raise SceneFileError("a scene file is a JSON object")
    if obj.get("format") != FORMAT:
        raise SceneFileError(f"format must be {FORMAT!r}")
    unknown = set(obj) - {"format", "name", "objects", "cluster", "operator_moves", "seed"}
    if unknown:
        raise SceneFileError(f"unknown field(s) {', '.join(sorted(unknown))}")
    name = obj.get("name")
    if not isinstance(name, str) or not 1 <= len(name) <= 64:
        raise SceneFileError("name must be a string of 1..64 characters")
    objects = obj.get("objects") or []
    if not isinstance(objects, list):
        raise SceneFileError("objects must be a list")
    placements = [_placement(o, f"objects[{i}]", base_dir, True) for i, o in enumerate(objects)]
    cl = obj.get("cluster")
    if cl is not None:
        if not isinstance(cl, dict) or set(cl) - {"centre", "touching", "seed", "objects"}:
            raise SceneFileError("cluster must be {centre, touching, seed, objects}")
        c = cl.get("centre")
        if (not isinstance(c, list) or len(c) != 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v) for v in c)):
            raise SceneFileError("cluster.centre must be [x, y] in metres")
        if cl.get("touching", True) is not True:
            raise SceneFileError("cluster.touching: only touching clusters are built")
        seed = cl.get("seed", 0)
        if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed < 2**32:
            raise SceneFileError("cluster.seed must be an integer in 0..2^32-1")
        members = cl.get("objects")
        if not isinstance(members, list) or not members:
            raise SceneFileError("cluster.objects must be a non-empty list")
        free = [_placement(o, f"cluster.objects[{i}]", base_dir, False) for i, o in enumerate(members)]
        rng = np.random.default_rng(np.random.SeedSequence(seed))
        shapes = [p.shape() for p in free]
        placed = cluster(shapes, np.asarray(c, float), rng)
        placements += [replace(f, x=q.x, y=q.y, yaw=q.yaw) for f, q in zip(free, placed, strict=True)]
    if not placements:
        raise SceneFileError("a scene needs objects (objects or cluster)")
    if len(placements) > 40:
        raise SceneFileError(f"at most 40 objects, got {len(placements)}")
    moves_in = obj.get("operator_moves") or []
    if not isinstance(moves_in, list):
        raise SceneFileError("operator_moves must be a list")
    moves = []
    for i, m in enumerate(moves_in):
        where = f"operator_moves[{i}]"
        if not isinstance(m, dict) or set(m) - {"object", "x", "y", "yaw"}:
            raise SceneFileError(f"{where} must be {{object, x, y, yaw}}")
        k = m.get("object")
        if not isinstance(k, int) or isinstance(k, bool) or not 0 <= k < len(placements):
            raise SceneFileError(f"{where}.object must be an object index 0..{len(placements) - 1}")
        moves.append(OperatorMove(k, _number(m, "x", where), _number(m, "y", where),
                                  _number(m, "yaw", where, 0.0)))
    scene = SceneSpec(name, int(obj.get("seed", 0)) if isinstance(obj.get("seed", 0), int) else 0,
                      tuple(placements), tuple(moves))
    check_layout(scene, config or RobotConfig(), objects_where=_where(len(objects)))
    return scene


def _where(n_listed: int):  # noqa: ANN202 - a small closure
    def where(k: int) -> str:
        return f"objects[{k}]" if k < n_listed else f"cluster.objects[{k - n_listed}]"
    return where


def check_layout(scene: SceneSpec, config: RobotConfig, objects_where=lambda k: f"objects[{k}]") -> None:  # noqa: ANN001
    """Refuse overlapping footprints, objects off the table, and objects out of the arm's
    reach that no operator move brings in."""
    ws = config.workspace
    feet = [footprint_points(p.shape(), p.x, p.y, p.yaw) for p in scene.objects]
    for k, (p, f) in enumerate(zip(scene.objects, feet, strict=True)):
        w = objects_where(k)
        if (f[:, 0].min() < config.table_x[0] or f[:, 0].max() > config.table_x[1]
                or f[:, 1].min() < config.table_y[0] or f[:, 1].max() > config.table_y[1]):
            raise SceneFileError(f"{w}: the object at ({p.x:g}, {p.y:g}) is off the table "
                                 f"(x {config.table_x[0]:g}..{config.table_x[1]:g}, "
                                 f"y {config.table_y[0]:g}..{config.table_y[1]:g})")
        reachable = ws.contains(np.array([p.x, p.y, ws.z[0]]))
        if not reachable and not any(m.index == k and ws.contains(np.array([m.x, m.y, ws.z[0]]))
                                     for m in scene.operator_moves):
            raise SceneFileError(f"{w}: ({p.x:g}, {p.y:g}) is out of the arm's reach and no "
                                 "operator move brings it in")
    from scipy.spatial import cKDTree

    for a in range(len(feet)):
        tree = cKDTree(feet[a])
        for b in range(a + 1, len(feet)):
            if _inside(feet[b], scene.objects[a]) or _inside(feet[a], scene.objects[b]) or \
                    tree.query(feet[b])[0].min() < OVERLAP_M:
                raise SceneFileError(f"{objects_where(b)} overlaps {objects_where(a)}")


def _inside(points: np.ndarray, p: Placement) -> bool:
    """Any of (M, 2) points strictly inside the footprint rectangle (or disc) of `p`."""
    s = p.shape()
    c, si = np.cos(p.yaw), np.sin(p.yaw)
    local = (points - np.array([p.x, p.y])) @ np.array([[c, -si], [si, c]])
    if s.kind in ("cylinder", "sphere"):
        return bool(np.any(np.hypot(local[:, 0], local[:, 1]) < s.size[0] - INSIDE_M))
    length, width = s.footprint
    return bool(np.any((np.abs(local[:, 0]) < length / 2 - INSIDE_M)
                       & (np.abs(local[:, 1]) < width / 2 - INSIDE_M)))


def read_json_file(p: Path, what: str, error: type[ValueError]) -> Any:
    """The JSON document in file `p`; `error` (one line, naming the file) when it is missing
    or not JSON. `what` names the kind of file ("scene", "object-set")."""
    try:
        return json.loads(p.read_text())
    except FileNotFoundError:
        raise error(f"no such {what} file: {p}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise error(f"{p}: not a JSON {what} file ({exc})") from None


def load_scene_file(path: str | Path, config: RobotConfig | None = None) -> SceneSpec:
    """Read and check a scene file; SceneFileError (a ValueError) naming the file and field."""
    p = Path(path)
    obj = read_json_file(p, "scene", SceneFileError)
    try:
        return parse_scene(obj, p.resolve().parent, config)
    except SceneFileError as exc:
        raise SceneFileError(f"{p.name}: {exc}") from None


def is_scene_file(scene: str | None) -> bool:
    """A scene reference that names a file (a path ending in .json)."""
    return scene is not None and scene.lower().endswith(".json")


def catalogue_names() -> list[str]:
    return [s.name for s in CATALOGUE]
