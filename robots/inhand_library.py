"""The object library from the command line: teach objects in the simulated hand, list,
rename, delete, and recognise a held object against the library.

    python -m robots.inhand_library teach LIB --set cups|SET.json [--object NAME ...] [--as NAME]
    python -m robots.inhand_library list LIB
    python -m robots.inhand_library rename LIB OLD NEW
    python -m robots.inhand_library delete LIB NAME
    python -m robots.inhand_library recognise LIB --set cups --object NAME [--criterion C]

Each prints one JSON object on stdout. A user error (unknown object, bad name, not a
library) prints one line on stderr and exits with status 2, changing nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from core.recognition import particle_filter as pf
from core.recognition.background import remove_background
from core.recognition.calibration import scale_map, with_scale
from core.recognition.exploration import ExplorationConfig
from core.recognition.features import FeatureConfig, view_features
from core.recognition.library import Library, check_name
from core.recognition.planners import PlannerConfig
from core.recognition.recogniser import Recogniser, RecognitionConfig
from core.recognition.view_map import MapGrid, ViewMaps
from robots.inhand import InHandConfig, InHandRobot, learned_calibration, teach
from robots.recognition_objects import SETS, object_set

_SET_HELP = f"object set: {', '.join(sorted(SETS))}, or a set file (nudge.object-set/1, .json)"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise ValueError(message)


def _parser(prog: str = "python -m robots.inhand_library") -> argparse.ArgumentParser:
    p = _Parser(prog=prog, description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("teach", help="explore objects in the hand and add them")
    t.add_argument("library")
    t.add_argument("--set", required=True, help=_SET_HELP)
    t.add_argument("--object", action="append", help="object of the set (default: all)")
    t.add_argument("--as", dest="as_name", help="store under this name (one object only)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--max-frames", type=int, default=320)
    s = sub.add_parser("list", help="the taught objects")
    s.add_argument("library")
    r = sub.add_parser("rename", help="rename an object")
    r.add_argument("library")
    r.add_argument("old")
    r.add_argument("new")
    d = sub.add_parser("delete", help="forget an object")
    d.add_argument("library")
    d.add_argument("name")
    g = sub.add_parser("recognise", help="hold an object and recognise it against the library")
    g.add_argument("library")
    g.add_argument("--set", required=True, help=_SET_HELP)
    g.add_argument("--object", required=True)
    g.add_argument("--criterion", choices=["variance", "entropy", "random"], default="variance")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--iterations", type=int, default=15)
    g.add_argument("--calibration-views", type=int, default=120,
                   help="held-out views per object for the per-cell likelihood scale (0: none)")
    return p


def _open(folder: str, create: bool = False) -> Library:
    path = Path(folder)
    if create and not (path / "index.json").exists():
        if path.exists() and any(path.iterdir()):
            raise ValueError(f"{folder} exists and is not a recognition library")
        rc = InHandConfig()
        lib = Library(MapGrid(rc.region), FeatureConfig(), folder=None)
        lib.save(path)
        return lib
    return Library.load(path)


def _spec(set_name: str, name: str):
    specs = {s.name: s for s in object_set(set_name)}
    if name not in specs:
        raise ValueError(f"no object {name!r} in the {set_name} set ({', '.join(specs)})")
    return specs[name]


def _listing(lib: Library) -> dict[str, Any]:
    return {"library": str(lib.folder), "objects": [
        {"name": o.name, "keyframes": int(len(o.keyframe_viewpoints)), "mark": o.provenance.get("mark")}
        for o in lib.objects.values()]}


def run(args: argparse.Namespace) -> dict[str, Any]:
    if args.command == "teach":
        names = args.object or [s.name for s in object_set(args.set)]
        specs = [_spec(args.set, n) for n in names]
        if args.as_name is not None:
            if len(specs) != 1:
                raise ValueError("--as names one object: give exactly one --object")
            check_name(args.as_name)
        if args.max_frames < 2:
            raise ValueError("--max-frames must be at least 2")
        lib = _open(args.library, create=True)
        rc = InHandConfig()
        rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(args.seed).spawn(len(specs) + 1)]
        robot = InHandRobot(rc, rngs[0])
        try:
            for spec, rng in zip(specs, rngs[1:], strict=True):
                if args.as_name is not None:
                    spec = replace(spec, name=args.as_name)
                teach(robot, spec, lib, rng, ExplorationConfig(max_frames=args.max_frames, region=rc.region))
        finally:
            robot.close()
        return _listing(lib)
    lib = _open(args.library)
    if args.command == "list":
        return _listing(lib)
    if args.command == "rename":
        lib.rename(args.old, args.new)
        return _listing(lib)
    if args.command == "delete":
        lib.delete(args.name)
        return _listing(lib)
    # recognise
    spec = _spec(args.set, args.object)
    if args.iterations < 0:
        raise ValueError("--iterations must be non-negative")
    if args.calibration_views < 0:
        raise ValueError("--calibration-views must be non-negative")
    maps = lib.maps()
    rc = InHandConfig()
    maps = _calibrated(lib, maps, args.set, args.calibration_views, rc)
    s_world, s_robot, s_filter = np.random.SeedSequence(args.seed).spawn(3)
    world = np.random.default_rng(s_world)
    cfg = RecognitionConfig(
        filter=pf.FilterConfig(sigma=lib.calibrated_sigma(), region=rc.region),
        planner=PlannerConfig(criterion=args.criterion, max_levels=3), region=rc.region,
        max_iterations=args.iterations)
    rec = Recogniser(maps, cfg)
    rng = np.random.default_rng(s_filter)
    robot = InHandRobot(rc, np.random.default_rng(s_robot))
    try:
        robot.hold(spec, float(world.uniform(-10.0, 10.0)))
        img, vp = robot.look(rc.region.sample_uniform(world, 1)[0])
        rec.start(rng, view_features(*remove_background(img, rng), lib.features), vp)
        while not rec.done:
            prop = rec.propose(rng)
            img, vp = robot.look(prop.viewpoint)
            rec.observe(rng, vp, view_features(*remove_background(img, rng), lib.features))
    finally:
        robot.close()
    p = rec.probabilities
    return {"held": spec.name, "recognised": lib.names[int(np.argmax(p))],
            "probabilities": dict(zip(lib.names, p.round(4).tolist(), strict=True)),
            "iterations": [{"viewpoint": it.viewpoint.round(2).tolist(), "entropy": round(it.entropy, 4)}
                           for it in rec.history]}


def _calibrated(lib: Library, maps: ViewMaps, set_name: str, n_views: int, rc: InHandConfig) -> ViewMaps:
    """The maps with the per-cell likelihood scale of `core.recognition.calibration`, from
    held-out views (rendered once, cached beside the library) of the library's objects that
    belong to the set; objects under other names keep the library's sigma (scale 1)."""
    by_name = {s.name: s for s in object_set(set_name)}
    known = [n for n in lib.names if n in by_name]
    if n_views == 0 or not known or lib.folder is None:
        return maps
    views = dict(zip(known, learned_calibration(lib.folder, [by_name[n] for n in known], n_views,
                                                10.0, 0, rc, lib.features), strict=True))
    empty = (np.zeros((0, 2)), np.zeros((0, maps.dim), np.float32))
    return with_scale(maps, scale_map(maps, [views.get(n, empty) for n in lib.names]))


def main(argv: Sequence[str] | None = None, prog: str = "python -m robots.inhand_library") -> int:
    try:
        args = _parser(prog).parse_args(argv)
        result = run(args)
    except ValueError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    json.dump(result, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
