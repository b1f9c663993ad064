"""The object library: taught objects, their keyframes and view-estimate maps, on disk.

A library is a folder: `index.json` (format "nudge.recognition-library/1", the map grid, the
feature settings, the object names in order) and one `<name>.npz` per object holding its
keyframes, held-out views and its precomputed view-estimate map, so that recognition loads
maps instead of recomputing them. Object indices (the filter's pi_i) are positions in the
index order.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from core.recognition.features import FeatureConfig
from core.recognition.knn import KnnRecogniser
from core.recognition.view_map import MapGrid, ViewMaps, build_view_map
from core.recognition.view_sphere import to_unit

FORMAT = "nudge.recognition-library/1"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def check_name(name: str) -> str:
    """An object name: 1-64 of letters, digits, '_', '.', '-' (it becomes a file name)."""
    if not isinstance(name, str) or not _NAME.match(name) or name.endswith(".npz"):
        raise ValueError(f"bad object name {name!r}: use 1-64 letters, digits, '_', '.', '-'")
    return name


@dataclass
class ObjectModel:
    """One taught object.

    keyframe_viewpoints (F, 2) degrees, keyframe_features (F, D) float32; heldout_* the same
    for views not kept as keyframes; map_features (n_el, n_az, D) and map_learned (n_el, n_az)
    its view-estimate map on the library's grid; provenance: what made it.
    """

    name: str
    keyframe_viewpoints: np.ndarray
    keyframe_features: np.ndarray
    heldout_viewpoints: np.ndarray
    heldout_features: np.ndarray
    map_features: np.ndarray
    map_learned: np.ndarray
    provenance: dict[str, Any] = field(default_factory=dict)


class Library:
    """Taught objects on one view-sphere grid; optionally backed by a folder.

    grid: the shared map grid; features: the descriptor settings every object was taught
    with; map_k / learned_radius_deg: the interpolation of build_view_map.
    """

    def __init__(self, grid: MapGrid | None = None, features: FeatureConfig | None = None,
                 folder: str | Path | None = None, map_k: int = 4,
                 learned_radius_deg: float = 15.0) -> None:
        self.grid = grid or MapGrid()
        self.features = features or FeatureConfig()
        self.folder = Path(folder) if folder is not None else None
        self.map_k = int(map_k)
        self.learned_radius_deg = float(learned_radius_deg)
        self.objects: dict[str, ObjectModel] = {}
        self._maps: ViewMaps | None = None

    # -------------------------------------------------------------- editing

    @property
    def names(self) -> list[str]:
        return list(self.objects)

    def add(self, name: str, keyframe_viewpoints: np.ndarray, keyframe_features: np.ndarray,
            heldout_viewpoints: np.ndarray | None = None, heldout_features: np.ndarray | None = None,
            provenance: dict[str, Any] | None = None) -> ObjectModel:
        """Teach (or re-teach) an object from its keyframes; builds and stores its map."""
        check_name(name)
        kv = np.asarray(keyframe_viewpoints, float)
        kf = np.asarray(keyframe_features, np.float32)
        if kf.ndim != 2 or kf.shape[1] != self.features.size:
            raise ValueError(f"keyframe features must be (F, {self.features.size}), got {kf.shape}")
        hv = np.zeros((0, 2)) if heldout_viewpoints is None else np.asarray(heldout_viewpoints, float)
        hf = (np.zeros((0, kf.shape[1]), np.float32) if heldout_features is None
              else np.asarray(heldout_features, np.float32))
        mf, ml = build_view_map(kv, kf, self.grid, k=self.map_k, learned_radius_deg=self.learned_radius_deg)
        model = ObjectModel(name, kv, kf, hv.reshape(-1, 2), hf.reshape(-1, kf.shape[1]), mf, ml,
                            dict(provenance or {}))
        self.objects[name] = model
        self._maps = None
        if self.folder is not None:
            self._write_object(model)
            self._write_index()
        return model

    def delete(self, name: str) -> None:
        """Forget an object (and its file)."""
        if name not in self.objects:
            raise ValueError(f"no object {name!r} in the library")
        del self.objects[name]
        self._maps = None
        if self.folder is not None:
            (self.folder / f"{name}.npz").unlink(missing_ok=True)
            self._write_index()

    def rename(self, old: str, new: str) -> None:
        """Give an object another name (its index keeps its place)."""
        check_name(new)
        if old not in self.objects:
            raise ValueError(f"no object {old!r} in the library")
        if new in self.objects:
            raise ValueError(f"an object named {new!r} exists already")
        self.objects = {(new if k == old else k): v for k, v in self.objects.items()}
        self.objects[new].name = new
        if self.folder is not None:
            (self.folder / f"{old}.npz").unlink(missing_ok=True)
            self._write_object(self.objects[new])
            self._write_index()

    # -------------------------------------------------------------- use

    def maps(self) -> ViewMaps:
        """The stacked view-estimate maps (K, n_el, n_az, D) in index order (cached)."""
        if not self.objects:
            raise ValueError("the library is empty: teach an object first")
        if self._maps is None:
            objs = list(self.objects.values())
            self._maps = ViewMaps(self.grid, np.stack([o.map_features for o in objs]),
                                  np.stack([o.map_learned for o in objs]))
        return self._maps

    def knn(self, smoothing: float = 0.2) -> KnnRecogniser:
        """The vision-only baseline over every keyframe of the library."""
        objs = list(self.objects.values())
        feats = np.concatenate([o.keyframe_features for o in objs])
        labels = np.concatenate([np.full(len(o.keyframe_features), i) for i, o in enumerate(objs)])
        return KnnRecogniser(feats, labels, len(objs), smoothing)

    def heldout_distances(self) -> np.ndarray:
        """||z - V_est[object, viewpoint]|| of every held-out view against its own map (H,)."""
        maps = self.maps()
        out = []
        for i, o in enumerate(self.objects.values()):
            if len(o.heldout_features) == 0:
                continue
            exp, _ = maps.lookup(np.full(len(o.heldout_viewpoints), i), o.heldout_viewpoints)
            out.append(np.linalg.norm(exp - o.heldout_features, axis=1))
        return np.concatenate(out) if out else np.zeros(0)

    def keyframe_loo_distances(self) -> np.ndarray:
        """Leave-one-out distances of every keyframe (F,): its features against the map's
        interpolation from its `map_k` nearest *other* keyframes (weights as in
        build_view_map). Always available; on the simulated sets their median is within 3%
        of the held-out views' (cups 0.064 vs 0.062, boxes 0.076 vs 0.077)."""
        out = []
        for o in self.objects.values():
            vp, f = o.keyframe_viewpoints, o.keyframe_features.astype(np.float64)
            if len(vp) < 2:
                continue
            kk = min(self.map_k, len(vp) - 1)
            chord, idx = cKDTree(to_unit(vp)).query(to_unit(vp), k=kk + 1)
            chord, idx = np.asarray(chord)[:, 1:], np.asarray(idx)[:, 1:]
            angle = np.degrees(2.0 * np.arcsin(np.clip(chord / 2.0, 0.0, 1.0)))
            w = 1.0 / (angle + 0.5)
            w /= w.sum(axis=1, keepdims=True)
            out.append(np.linalg.norm(np.einsum("fk,fkd->fd", w, f[idx]) - f, axis=1))
        return np.concatenate(out) if out else np.zeros(0)

    def calibrated_sigma(self, quantile: float = 0.5, scale: float = 1.5, default: float = 0.1,
                         min_heldout: int = 20) -> float:
        """A likelihood scale from held-out views: `scale` times the `quantile` of their
        distance to their own map.

        The held-out distance is measured at the view's exact pose, but particles sit a few
        degrees off it and the grasp is not known: the scale is 1.5 by default, chosen on the
        training set `robots/object_sets/tins.json` among 1, 1.25, 1.5, 2 and 3 (the plain
        median makes the filter overconfident).
        Exploration keeps few held-out views of objects whose look changes fast (almost every
        frame of a box becomes a keyframe; one box library had none): with fewer than
        `min_heldout`, the keyframes' leave-one-out distances are pooled in. `default` only
        when there is nothing at all."""
        if not 0.0 <= quantile <= 1.0 or scale <= 0:
            raise ValueError("quantile must lie in [0, 1] and scale be positive")
        d = self.heldout_distances()
        if d.size < min_heldout:
            d = np.concatenate([d, self.keyframe_loo_distances()])
        return scale * float(np.quantile(d, quantile)) if d.size else float(default)

    # -------------------------------------------------------------- storage

    def _write_index(self) -> None:
        assert self.folder is not None
        self.folder.mkdir(parents=True, exist_ok=True)
        index = {"format": FORMAT, "grid": self.grid.to_dict(),
                 "features": self.features.__dict__, "map_k": self.map_k,
                 "learned_radius_deg": self.learned_radius_deg, "objects": self.names}
        tmp = self.folder / "index.json.tmp"
        tmp.write_text(json.dumps(index, indent=1))
        tmp.replace(self.folder / "index.json")

    def _write_object(self, o: ObjectModel) -> None:
        assert self.folder is not None
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / f"{o.name}.npz"
        with open(path.with_suffix(".tmp"), "wb") as fh:
            np.savez_compressed(fh, keyframe_viewpoints=o.keyframe_viewpoints,
                                keyframe_features=o.keyframe_features,
                                heldout_viewpoints=o.heldout_viewpoints,
                                heldout_features=o.heldout_features,
                                map_features=o.map_features, map_learned=o.map_learned,
                                provenance=np.array(json.dumps(o.provenance)))
        path.with_suffix(".tmp").replace(path)

    def save(self, folder: str | Path) -> None:
        """Write the whole library to `folder` (and keep it as the backing folder)."""
        self.folder = Path(folder)
        for o in self.objects.values():
            self._write_object(o)
        self._write_index()

    @staticmethod
    def load(folder: str | Path) -> Library:
        """Open a library folder written by `save` (maps are read, not rebuilt)."""
        folder = Path(folder)
        try:
            index = json.loads((folder / "index.json").read_text())
        except FileNotFoundError:
            raise ValueError(f"{folder} is not a recognition library (no index.json)") from None
        except json.JSONDecodeError as exc:
            raise ValueError(f"{folder}/index.json is not JSON: {exc}") from None
        if index.get("format") != FORMAT:
            raise ValueError(f"{folder}/index.json is not a {FORMAT} file")
        lib = Library(MapGrid.from_dict(index["grid"]), FeatureConfig(**index["features"]),
                      None, int(index["map_k"]), float(index["learned_radius_deg"]))
        for name in index["objects"]:
            with np.load(folder / f"{check_name(name)}.npz") as z:
                lib.objects[name] = ObjectModel(
                    name, z["keyframe_viewpoints"], z["keyframe_features"], z["heldout_viewpoints"],
                    z["heldout_features"], z["map_features"], z["map_learned"],
                    json.loads(str(z["provenance"])))
        lib.folder = folder
        return lib
