"""Object sets for in-hand recognition from files (`nudge.object-set/1`).

```json
{"format": "nudge.object-set/1", "name": "my-parts",
 "objects": [
   {"name": "tin-red", "mark": "red label",
    "panels": [{"centre": [0, 0, 0], "half_extents": [0.03, 0.03, 0.04], "yaw": 0.0,
                "rgb": [0.5, 0.5, 0.5], "shape": "cylinder"}]},
   {"name": "duck", "urdf": "duck_vhacd.urdf", "scale": 1.0, "texture": "none"},
   {"name": "part-7", "mesh": "parts/part7.stl", "scale": 0.001, "texture": "auto"}]}
```

- An object is either `panels` (the built-in sets' form, `robots.recognition_objects.Panel`:
  `centre` and `half_extents` in metres in the object's frame, z up, `yaw` radians about z,
  `rgb` in [0, 1], `shape` "box" or "cylinder" about z, radius half_extents[0]) or a model:
  `urdf` or `mesh` (OBJ or STL), resolved relative to the set file, then in `pybullet_data`,
  with `scale` (default 1) and `texture`: "auto" (a seeded print, on models with texture
  coordinates), "none" (as the model comes) or an image path. `mark` (optional) says what
  tells the object apart, for reports.
- Names are 1-64 letters, digits, '_', '.', '-' (they become file names) and unique; a set
  has 2..40 objects. A model must fit in the hand's view: at most `MAX_EXTENT_M` across.

A bad file is refused with one error naming the field (`objects[2].urdf: no such file ...`).
A set's `digest` is the SHA-256 of its canonical JSON together with the bytes of every file
it uses (models, the meshes a URDF names, texture images): learned libraries are cached
under it, so editing a model re-teaches the set.
"""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from core.recognition.library import check_name
from robots.recognition_objects import ObjectSpec, Panel
from robots.scene import Model
from robots.scene_file import model_file, read_json_file, resolve_model

FORMAT = "nudge.object-set/1"
#: the largest extent (metres) of a held model: the head camera sees about 0.18 m at the object
MAX_EXTENT_M = 0.15
MAX_OBJECTS = 40
_SET_KEYS = {"format", "name", "objects"}
_PANEL_OBJECT_KEYS = {"name", "panels", "mark"}
_MODEL_OBJECT_KEYS = {"name", "urdf", "mesh", "scale", "texture", "mark"}
_PANEL_KEYS = {"centre", "half_extents", "yaw", "rgb", "shape"}
_URDF_FILE = re.compile(r'filename\s*=\s*"([^"]+)"')


class ObjectSetError(ValueError):
    """An object-set file that cannot be used; the message names the field at fault."""


@dataclass(frozen=True)
class ObjectSet:
    """A checked object set: its name, its objects (in file order), and its digest (hex)."""

    name: str
    objects: tuple[ObjectSpec, ...]
    digest: str


def is_object_set_file(ref: str | None) -> bool:
    """A set reference that names a file (a path ending in .json)."""
    return ref is not None and ref.lower().endswith(".json")


def _vector(v: Any, n: int, where: str, lo: float = -np.inf, hi: float = np.inf) -> tuple[float, ...]:
    if (not isinstance(v, list) or len(v) != n
            or not all(isinstance(x, int | float) and not isinstance(x, bool) and np.isfinite(x) for x in v)):
        raise ObjectSetError(f"{where} must be a list of {n} finite numbers")
    if not all(lo <= float(x) <= hi for x in v):
        raise ObjectSetError(f"{where} must lie in {lo:g}..{hi:g}")
    return tuple(float(x) for x in v)


def _panel(p: Any, where: str) -> Panel:
    if not isinstance(p, dict):
        raise ObjectSetError(f"{where} must be an object")
    unknown = set(p) - _PANEL_KEYS
    if unknown:
        raise ObjectSetError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
    for key in ("centre", "half_extents", "rgb"):
        if key not in p:
            raise ObjectSetError(f"{where}.{key} is missing")
    centre = _vector(p["centre"], 3, f"{where}.centre", -MAX_EXTENT_M, MAX_EXTENT_M)
    half = _vector(p["half_extents"], 3, f"{where}.half_extents", 0.0, MAX_EXTENT_M / 2)
    if min(half) <= 0:
        raise ObjectSetError(f"{where}.half_extents must be positive")
    rgb = _vector(p["rgb"], 3, f"{where}.rgb", 0.0, 1.0)
    yaw = p.get("yaw", 0.0)
    if isinstance(yaw, bool) or not isinstance(yaw, int | float) or not np.isfinite(yaw):
        raise ObjectSetError(f"{where}.yaw must be a finite number (radians)")
    shape = p.get("shape", "box")
    if shape not in ("box", "cylinder"):
        raise ObjectSetError(f"{where}.shape must be box or cylinder, got {shape!r}")
    return Panel(centre, half, float(yaw), rgb, shape)  # type: ignore[arg-type]


def _file_digest(h: Any, path: Path) -> None:
    h.update(path.name.encode())
    h.update(hashlib.sha256(path.read_bytes()).digest())


def _model_files(path: Path) -> list[Path]:
    """The files a model is made of: itself and, for a URDF, the meshes and textures it names
    (those that exist; pybullet reports the others when it loads the model)."""
    files = [path]
    if path.suffix.lower() == ".urdf":
        try:
            text = path.read_text(errors="replace")
        except OSError:
            return files
        for ref in _URDF_FILE.findall(text):
            f = (path.parent / ref.removeprefix("package://")).resolve()
            if f.is_file() and f not in files:
                files.append(f)
                mtl = f.with_suffix(".mtl")
                if f.suffix.lower() == ".obj" and mtl.is_file() and mtl not in files:
                    files.append(mtl)
    elif path.suffix.lower() == ".obj" and path.with_suffix(".mtl").is_file():
        files.append(path.with_suffix(".mtl"))
    return files


def _model(o: dict[str, Any], where: str, base_dir: Path | None, h: Any) -> Model:
    kind = "urdf" if "urdf" in o else "mesh"
    ref = o[kind]
    if not isinstance(ref, str) or not ref:
        raise ObjectSetError(f"{where}.{kind} must be a file name")
    path = model_file(ref, kind, where, base_dir, ObjectSetError, "set file")
    scale = o.get("scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not 1e-4 <= scale <= 100:
        raise ObjectSetError(f"{where}.scale must be a number in 0.0001..100")
    texture = o.get("texture", "auto")
    if not isinstance(texture, str) or not texture:
        raise ObjectSetError(f"{where}.texture must be auto, none or an image path")
    files = _model_files(path)
    if texture not in ("auto", "none"):
        try:
            tex = resolve_model(texture, base_dir)
        except FileNotFoundError:
            raise ObjectSetError(f"{where}.texture: no such image {texture!r}") from None
        texture = str(tex)
        files.append(tex)
    for f in files:
        _file_digest(h, f)
    model = Model(kind, str(path), float(scale), texture, 0.0)
    try:
        from robots.model_bounds import model_box

        box = model_box(model)
    except (RuntimeError, ValueError) as exc:
        raise ObjectSetError(f"{where}.{kind}: {path.name} cannot be loaded: {exc}") from None
    extent = max(box[:3])
    if extent > MAX_EXTENT_M:
        raise ObjectSetError(f"{where}.scale: {path.name} is {extent:.3f} m across at scale "
                             f"{scale:g}; the hand holds objects up to {MAX_EXTENT_M:g} m")
    return Model(kind, str(path), float(scale), texture, 0.0, box)


def _object(o: Any, where: str, base_dir: Path | None) -> ObjectSpec:
    if not isinstance(o, dict):
        raise ObjectSetError(f"{where} must be an object")
    if "name" not in o:
        raise ObjectSetError(f"{where}.name is missing")
    try:
        name = check_name(o["name"])
    except ValueError as exc:
        raise ObjectSetError(f"{where}.name: {exc}") from None
    kinds = [k for k in ("panels", "urdf", "mesh") if k in o]
    if len(kinds) != 1:
        raise ObjectSetError(f"{where} needs exactly one of panels, urdf, mesh")
    allowed = _PANEL_OBJECT_KEYS if kinds[0] == "panels" else _MODEL_OBJECT_KEYS - {
        "urdf" if kinds[0] == "mesh" else "mesh"}
    unknown = set(o) - allowed
    if unknown:
        raise ObjectSetError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
    mark = o.get("mark", "")
    if not isinstance(mark, str):
        raise ObjectSetError(f"{where}.mark must be a string")
    h = hashlib.sha256(json.dumps(o, sort_keys=True).encode())
    if kinds[0] == "panels":
        panels = o["panels"]
        if not isinstance(panels, list) or not panels:
            raise ObjectSetError(f"{where}.panels must be a non-empty list")
        if len(panels) > 200:
            raise ObjectSetError(f"{where}.panels: at most 200 panels, got {len(panels)}")
        spec_panels = tuple(_panel(p, f"{where}.panels[{i}]") for i, p in enumerate(panels))
        return ObjectSpec(name, spec_panels, mark, digest=h.hexdigest())
    model = _model(o, where, base_dir, h)
    return ObjectSpec(name, (), mark or Path(model.path).name, model=model, digest=h.hexdigest())


def parse_object_set(obj: Any, base_dir: Path | None = None) -> ObjectSet:
    """The `ObjectSet` of a `nudge.object-set/1` document; ObjectSetError naming the field.
    Model files are resolved relative to `base_dir`, then in pybullet_data."""
    if not isinstance(obj, dict):
        raise ObjectSetError("an object-set file is a JSON object")
    if obj.get("format") != FORMAT:
        raise ObjectSetError(f"format must be {FORMAT!r}")
    unknown = set(obj) - _SET_KEYS
    if unknown:
        raise ObjectSetError(f"unknown field(s) {', '.join(sorted(unknown))}")
    name = obj.get("name")
    try:
        check_name(name)  # type: ignore[arg-type]
    except ValueError:
        raise ObjectSetError("name must be 1-64 letters, digits, '_', '.', '-'") from None
    objects = obj.get("objects")
    if not isinstance(objects, list):
        raise ObjectSetError("objects must be a list")
    if not 2 <= len(objects) <= MAX_OBJECTS:
        raise ObjectSetError(f"objects: a set needs 2..{MAX_OBJECTS} objects to tell apart, "
                             f"got {len(objects)}")
    specs = []
    seen: dict[str, int] = {}
    for i, o in enumerate(objects):
        s = _object(o, f"objects[{i}]", base_dir)
        if s.name in seen:
            raise ObjectSetError(f"objects[{i}].name: {s.name!r} is already objects[{seen[s.name]}]")
        seen[s.name] = i
        specs.append(s)
    digest = hashlib.sha256("".join(s.digest for s in specs).encode()).hexdigest()
    return ObjectSet(name, tuple(specs), digest)  # type: ignore[arg-type]


def load_object_set(path: str | Path) -> ObjectSet:
    """Read and check an object-set file; ObjectSetError (a ValueError) naming the file and
    the field."""
    p = Path(path).expanduser()
    obj = read_json_file(p, "object-set", ObjectSetError)
    try:
        return parse_object_set(obj, p.resolve().parent)
    except ObjectSetError as exc:
        raise ObjectSetError(f"{p.name}: {exc}") from None
