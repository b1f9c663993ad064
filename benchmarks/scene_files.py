"""`--scene-file FILE...`: run an experiment's scenes from scene files (`nudge.scene/1`)
instead of the built-in generator. Each file is one scene (its layout is the file's; the
trial's seed still drives the tracker's random stream); a folder stands for its *.json files
in name order. Every file is checked before anything runs: a bad one is one line, exit 2."""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path
from typing import Any


def add_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scene-file", nargs="+", default=None, metavar="FILE",
                        help="scene files (nudge.scene/1) or folders of them: one scene each, "
                             "instead of --scenes built-in scenes")


def scene_files(args: argparse.Namespace) -> list[Path]:
    """The checked scene files of `--scene-file` ([] when not given); ValueError naming the
    file and field of the first bad one."""
    from robots.scene_file import load_scene_file

    given = getattr(args, "scene_file", None) or []
    files: list[Path] = []
    for item in given:
        p = Path(item)
        if p.is_dir():
            found = sorted(p.glob("*.json"))
            if not found:
                raise ValueError(f"no scene files (*.json) in {p}")
            files += found
        else:
            files.append(p)
    for f in files:
        load_scene_file(f)
    return [f.resolve() for f in files]


def scene_trials(files: list[Path], config: dict[str, Any], seed: int) -> list[tuple[dict[str, Any], int]]:
    """One trial per file: its path as the scene, its content's hash in the config (an edited
    file is a new trial for the sweep store), seeds seed*1000 + index."""
    return [({**config, "scene": str(f), "scene_sha1": hashlib.sha1(f.read_bytes()).hexdigest()[:12]},
             seed * 1000 + i) for i, f in enumerate(files)]
