"""`nudge reperceive RECORDING [--radius R] [--out FILE]`: perception again on a recording.

The recorded RGB-D frames and poses go through the part tracker with the recording's settings
(or a new part radius); every recorded push is mapped to the new part nearest to where the
pushed part's centre was, and a new interaction log (`nudge.interaction-log/1`) is written to
stdout or FILE. Ground truth comes from the recorded simulator labels when present. A bad
recording or setting is a ValueError (one line, exit status 2 from the command line).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from typing import Any

import numpy as np

from core.parts.cloud import View
from core.parts.tracker import PartTracker, TrackerConfig
from core.parts.truth import part_links
from core.segmentation.interaction_log import UNSEEN, InteractionLog
from robots.recording import RecordedObservation, load_recording


def recorded_views(rec: RecordedObservation) -> list[View]:
    a = rec.arrays
    depth = rec.depth()
    labels = a.get("labels")
    return [View(a["rgb"][v], depth[v], a["K"][v], a["T_robot_camera"][v], a["valid"][v],
                 None if labels is None else labels[v].astype(np.int64))
            for v in range(len(depth))]


def reperceive(folder: str, radius: float | None = None, seed: int | None = None
               ) -> InteractionLog:
    """The interaction log perception makes of a recording, with an optional new radius."""
    meta, observations = load_recording(folder)
    cfg = TrackerConfig.from_dict(meta["tracker"]) if "tracker" in meta else TrackerConfig()
    if radius is not None:
        if not (isinstance(radius, int | float) and 0.005 <= radius <= 0.5):
            raise ValueError(f"--radius {radius}: give a part radius in metres, 0.005..0.5")
        cfg = replace(cfg, radius=float(radius))
    root = int(meta.get("seed", 0) if seed is None else seed)
    rng = np.random.default_rng(np.random.SeedSequence(root).spawn(2)[1])
    tracker = PartTracker(cfg)
    first = observations[0]
    tracker.first(recorded_views(first))
    link_object = first.arrays.get("link_object")
    objects = _objects(tracker, 0, link_object)
    actions: list[int] = []
    rows: list[np.ndarray] = []
    for rec in observations[1:]:
        pushed = rec.kind == "push"
        if pushed:
            centre = np.asarray((rec.push or {}).get("part_centre", np.zeros(3)), float)
            born = tracker.born <= tracker.n_steps
            d = np.linalg.norm(tracker.centres - centre, axis=1)
            d[~born] = np.inf
            actions.append(int(np.argmin(d)))
        res = tracker.step(recorded_views(rec), rng, pushed=pushed)
        n_old = len(objects)
        if res.n_new:
            objects = np.r_[objects, _objects(tracker, n_old, link_object)]
        if pushed:
            rows.append(res.observed.copy())
    n = tracker.n_parts
    observed = np.full((len(rows), n), UNSEEN, np.int8)
    for t, r in enumerate(rows):
        observed[t, : len(r)] = r
    gt = None if link_object is None else tuple(int(o) if o >= 0 else None for o in objects)
    prov: dict[str, Any] = {"reperceived_from": str(folder), "seed": root,
                            "settings": {"part_radius": cfg.radius,
                                         "movement_threshold": cfg.move_threshold,
                                         "ransac_iterations": cfg.ransac_iterations},
                            "source": meta, "time": time.time()}
    try:
        from core.provenance import code_version

        prov["code_version"] = code_version()
    except ImportError:  # the server package is optional here
        pass
    return InteractionLog(n, np.asarray(actions, np.int64), observed,
                          positions=tracker.positions, born=tracker.born, ground_truth=gt,
                          provenance=prov)


def _objects(tracker: PartTracker, start: int, link_object: np.ndarray | None) -> np.ndarray:
    n = tracker.n_parts - start
    if link_object is None or tracker.last is None:
        return np.full(n, -1, np.int64)
    _, objs, _ = part_links(tracker.last.members[start:], tracker.last.cloud.labels,
                            link_object)
    return objs


def run_reperceive(args: argparse.Namespace) -> int:
    """The command: writes the log JSON to `args.out` or stdout; returns the exit status."""
    log = reperceive(args.recording, args.radius)
    text = json.dumps(log.to_json())
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write(text + "\n")
    else:
        sys.stdout.write(text + "\n")
    return 0
