"""Scene names the built-in episodes accept, checked without building anything (the server
refuses an unknown scene when a session is asked for, not when the robot first starts)."""

from __future__ import annotations

import importlib
from collections.abc import Callable

#: factories whose scenes are checked here (others may carry a `check_scene(scene)` of their own)
_SEGMENTATION_SIM = "robots.episodes.segmentation:SimEpisode"
_RECOGNITION_SIM = "robots.episodes.recognition:RecognitionEpisode"
DEFAULT_SEGMENTATION_SCENE = "cluster4"
DEFAULT_OBJECT_SET = "cups"


def parse_object_scene(scene: str | None) -> tuple[str, str | None]:
    """A recognition scene: "cups" -> ("cups", None); "cups:cup-plain" -> ("cups", "cup-plain");
    an object-set file (`nudge.object-set/1`, a path ending in .json), optionally with the
    held object: "my/set.json:part-7" -> ("my/set.json", "part-7"). A file is read and
    checked in full (fields, model files, names). ValueError for an unknown object set, a bad
    set file (one line naming the field) or an object not in the set."""
    from robots.recognition_objects import SETS, object_set

    s = (scene or DEFAULT_OBJECT_SET).strip()
    low = s.lower()
    if low.endswith(".json"):
        set_name, obj = s, ""
    elif ".json:" in low:
        cut = low.rindex(".json:") + len(".json")
        set_name, obj = s[:cut], s[cut + 1:]
    else:
        set_name, _, obj = s.partition(":")
        if set_name not in SETS:
            raise ValueError(f"unknown object set {set_name!r} (choose from {', '.join(SETS)}, "
                             "or a set file: nudge.object-set/1, .json)")
    names = [o.name for o in object_set(set_name)] if obj or set_name not in SETS else []
    if obj and obj not in names:
        raise ValueError(f"no object {obj!r} in the {set_name} set ({', '.join(names)})")
    return set_name, (obj or None)


def check_segmentation_scene(scene: str | None) -> str:
    """The pybullet scene: a built-in name (default cluster4) or a scene file
    (`nudge.scene/1`, a path ending in .json), which is read and checked in full (objects,
    files, overlaps, reach). ValueError for an unknown name or a bad file, naming the field."""
    from robots.scene import SCENES
    from robots.scene_file import is_scene_file, load_scene_file

    name = scene or DEFAULT_SEGMENTATION_SCENE
    if is_scene_file(name):
        load_scene_file(name)
        return name
    if name not in SCENES:
        raise ValueError(f"unknown scene {name!r}; known: {', '.join(SCENES)}, or a scene file "
                         "(nudge.scene/1, .json)")
    return name


def check_scene(factory: str, scene: str | None) -> None:
    """Refuse (ValueError) a scene the episode `factory` ('module:callable') would not build.
    The built-in pybullet episodes are checked here; another factory is checked by its own
    `check_scene(scene)` attribute if it has one (which imports its module), else not."""
    if factory == _SEGMENTATION_SIM:
        check_segmentation_scene(scene)
        return
    if factory == _RECOGNITION_SIM:
        parse_object_scene(scene)
        return
    if factory.startswith("robots.episodes.synthetic:"):
        return  # synthetic scenes take any name
    module, _, attr = factory.partition(":")
    try:
        obj: object = importlib.import_module(module)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"the robot factory {factory!r} cannot be loaded: {exc}") from None
    check: Callable[[str | None], object] | None = getattr(obj, "check_scene", None)
    if callable(check):
        check(scene)
