"""`--scene-file FILE...`: run an experiment's scenes from scene files (`nudge.scene/1`)
instead of the built-in generator. Each file is one scene (its layout is the file's; the
trial's seed still drives the tracker's random stream); a folder stands for its *.json files
in name order. Every file is checked before anything runs: a bad one is one line, exit 2.

The helpers here are shared by the benches that take scene files (pipeline, selection,
visual): expanding and checking the files of a flag, keeping a trial set apart from the
scenes that tuned anything (calibration, training), spreading trials over the files, and the
file's content hash that every trial config carries (an edited file is a new trial for the
sweep store).
"""

from __future__ import annotations

import argparse
import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def add_argument(parser: argparse.ArgumentParser, flag: str = "--scene-file",
                 help: str | None = None) -> None:
    """A flag taking scene files or folders of them (`nargs="+"`); its value is read back with
    `scene_files(args, flag)`."""
    parser.add_argument(flag, nargs="+", default=None, metavar="FILE",
                        help=help or "scene files (nudge.scene/1) or folders of them: one "
                                     "scene each, instead of --scenes built-in scenes")


def _dest(flag: str) -> str:
    return flag.lstrip("-").replace("-", "_")


def expand(items: Sequence[str | Path], flag: str = "--scene-file") -> list[Path]:
    """The checked scene files of `items` (a folder: its *.json files in name order),
    resolved; ValueError naming the flag (for a folder without files) or the file and field
    of the first bad one (`robots.scene_file.load_scene_file`)."""
    from robots.scene_file import load_scene_file

    files: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(p.glob("*.json"))
            if not found:
                raise ValueError(f"{flag}: no scene files (*.json) in {p}")
            files += found
        else:
            files.append(p)
    for f in files:
        load_scene_file(f)
    return [f.resolve() for f in files]


def scene_files(args: argparse.Namespace, flag: str = "--scene-file") -> list[Path]:
    """The checked scene files of `flag` in `args` ([] when not given); ValueError naming the
    file and field of the first bad one."""
    return expand(getattr(args, _dest(flag), None) or [], flag)


def file_sha1(path: Path) -> str:
    """The first 12 hex digits of the SHA-1 of the file's bytes."""
    return hashlib.sha1(Path(path).read_bytes()).hexdigest()[:12]


def refuse_overlap(trial_files: Sequence[Path], tuning_files: Sequence[Path],
                   trial_flag: str, tuning_flag: str) -> None:
    """ValueError when a scene is both a trial scene and a tuning (calibration, training)
    scene: the same file, or a copy of it (the same bytes)."""
    tuning = {Path(f).resolve(): f for f in tuning_files}
    by_hash = {file_sha1(f): f for f in tuning_files}
    for f in trial_files:
        other = tuning.get(Path(f).resolve()) or by_hash.get(file_sha1(f))
        if other is not None:
            same = "" if Path(other).resolve() == Path(f).resolve() else f" (same content as {other})"
            raise ValueError(f"{f} is in both {trial_flag} and {tuning_flag}{same}: the "
                             "scenes that tune the experiment must be apart from those it "
                             "reports on")


def refuse_synthetic(world: str, files: Sequence[Path], flag: str) -> None:
    """ValueError for scene files with the synthetic world (it has no scene files)."""
    if files and world == "synthetic":
        raise ValueError(f"{flag} needs --world sim (the synthetic world draws its own scenes)")


def cycle(files: Sequence[Path], n: int | None, flag: str, count_flag: str) -> list[Path]:
    """The scene file of each of `n` trials: trial t on file t mod len(files) (so with more
    trials than files the files come round again, each trial with its own seed); one trial
    per file when `n` is None; [] without files. ValueError when `n` is smaller than the
    number of files (a file would be left out)."""
    if not files:
        return []
    if n is None:
        return list(files)
    if n < len(files):
        raise ValueError(f"{count_flag} {n} is fewer than the {len(files)} files of {flag}: "
                         f"give at least {len(files)} (trials go round the files)")
    return [files[t % len(files)] for t in range(n)]


def moved_objects(path: Path) -> list[int]:
    """The objects (indices over the file's `objects`, then its cluster's) that the file's
    operator moves put somewhere by hand, sorted."""
    from robots.scene_file import load_scene_file

    return sorted({m.index for m in load_scene_file(path).operator_moves})


def describe(files: Sequence[Path]) -> list[dict[str, Any]]:
    """For a summary's config: each file's name and content hash, in order."""
    return [{"file": Path(f).name, "sha1": file_sha1(f)} for f in files]


def scene_trials(files: list[Path], config: dict[str, Any], seed: int) -> list[tuple[dict[str, Any], int]]:
    """One trial per file: its path as the scene, its content's hash in the config (an edited
    file is a new trial for the sweep store), seeds seed*1000 + index."""
    return [({**config, "scene": str(f), "scene_sha1": file_sha1(f)}, seed * 1000 + i)
            for i, f in enumerate(files)]
