"""Recordings of observations: raw RGB-D frames and camera poses, compressed, with a manifest.

A recording folder holds one run per episode reset (`run_000`, `run_001`, ...); a restored
episode continues the run it was saved in. Layout of a run:
    manifest.json   {"format": "nudge.recording/1", "meta": {...}, "observations": [
                     {"file": "obs_0000.npz", "kind": "first" | "push" | "rescan",
                      "action": part id or null, "push": {start, direction, distance,
                      part_centre} or null, "time": robot seconds}, ...]}
    obs_NNNN.npz    rgb (V, H, W, 3) uint8, depth_mm10 (V, H, W) uint16 (0.1 mm units, 0 = no
                    depth), K (V, 3, 3), T_robot_camera (V, 4, 4), valid (V, H, W) bool and,
                    from the simulator, labels (V, H, W) int16 and link_object (L,).

Depth is stored in tenths of millimetres (range 6.5 m), losslessly enough for perception.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robots.protocol import Observation

FORMAT = "nudge.recording/1"


class Recorder:
    """Appends observations to the current run of a recording folder."""

    def __init__(self, root: str | Path, meta: dict[str, Any]) -> None:
        self.root = Path(root)
        self.folder = self.root
        self.manifest: dict[str, Any] = {"format": FORMAT, "meta": meta, "observations": []}

    def start(self, meta: dict[str, Any]) -> None:
        """Begin a new run with an empty manifest."""
        self.root.mkdir(parents=True, exist_ok=True)
        n = len(list(self.root.glob("run_*")))
        while (self.root / f"run_{n:03d}").exists():
            n += 1
        self.folder = self.root / f"run_{n:03d}"
        self.folder.mkdir()
        self.manifest = {"format": FORMAT, "meta": meta, "observations": []}
        self._write()

    def position(self) -> dict[str, Any]:
        """Where the recording stands (saved with the episode's state)."""
        return {"run": self.folder.name, "count": len(self.manifest["observations"])}

    def resume(self, position: dict[str, Any]) -> None:
        """Continue the run of a saved `position`, dropping what was recorded after it."""
        folder = self.root / str(position["run"])
        path = folder / "manifest.json"
        if not path.is_file():
            return  # the recording is gone: keep recording in the current run
        if folder != self.folder and self.folder != self.root:
            for f in self.folder.glob("*"):  # the run the reset before the restore began
                f.unlink()
            self.folder.rmdir()
        self.folder = folder
        self.manifest = json.loads(path.read_text(encoding="utf-8"))
        self.manifest["observations"] = self.manifest["observations"][: int(position["count"])]
        self._write()

    def add(self, obs: Observation, kind: str, action: int | None,
            push: dict[str, Any] | None) -> None:
        k = len(self.manifest["observations"])
        name = f"obs_{k:04d}.npz"
        fr = obs.frames
        arrays: dict[str, np.ndarray] = {
            "rgb": np.stack([f.rgb for f in fr]),
            "depth_mm10": np.stack([np.clip(np.round(f.depth * 1e4), 0, 65535) for f in fr]
                                   ).astype(np.uint16),
            "K": np.stack([f.K for f in fr]),
            "T_robot_camera": np.stack([f.T_robot_camera for f in fr]),
            "valid": np.stack([np.ones(f.depth.shape, bool) if f.self_mask is None
                               else ~f.self_mask for f in fr]),
        }
        if all(f.labels is not None for f in fr) and obs.link_object is not None:
            arrays["labels"] = np.stack([f.labels for f in fr]).astype(np.int16)
            arrays["link_object"] = np.asarray(obs.link_object)
        np.savez_compressed(self.folder / name, **arrays)
        self.manifest["observations"].append(
            {"file": name, "kind": kind, "action": action, "push": push, "time": obs.time})
        self._write()

    def _write(self) -> None:
        tmp = self.folder / "manifest.json.tmp"
        tmp.write_text(json.dumps(self.manifest), encoding="utf-8")
        tmp.replace(self.folder / "manifest.json")


@dataclass(frozen=True, eq=False)
class RecordedObservation:
    """One recorded observation: its manifest entry and arrays (see the module docstring)."""

    kind: str
    action: int | None
    push: dict[str, Any] | None
    arrays: dict[str, np.ndarray]

    def depth(self) -> np.ndarray:
        """(V, H, W) float32 metres."""
        return self.arrays["depth_mm10"].astype(np.float32) * 1e-4


def load_recording(folder: str | Path) -> tuple[dict[str, Any], list[RecordedObservation]]:
    """(meta, observations) of a recording folder; ValueError if it is not one."""
    folder = Path(folder)
    runs = sorted(folder.glob("run_*/manifest.json"))
    if not (folder / "manifest.json").is_file() and runs:
        folder = runs[-1].parent  # a recording folder: its latest run
    path = folder / "manifest.json"
    if not path.is_file():
        raise ValueError(f"{folder}: not a recording (no manifest.json)")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} manifest")
    out = []
    for entry in manifest.get("observations", []):
        with np.load(folder / entry["file"]) as z:
            arrays = {k: z[k] for k in z.files}
        out.append(RecordedObservation(entry["kind"], entry.get("action"), entry.get("push"),
                                       arrays))
    if not out or out[0].kind != "first":
        raise ValueError(f"{folder}: the recording has no first observation")
    return manifest.get("meta", {}), out
