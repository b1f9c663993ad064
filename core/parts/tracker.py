"""Parts and their tracking across pushes (van Hoof et al. 2014, Sec. III-A and III-B).

Parts: a 3-D grid of centres (spacing `grid`, default the radius r) over the fused cloud; a
part is every point within r of its centre. Points not covered by a part get new parts (their
`born` step is the number of pushes done). Parts overlap.

Tracking: each part carries the SIFT key points inside it. After a push the part's key points
are matched to the new observation's and a rigid transform of the part's local frame is fitted
with RANSAC (`core.parts.ransac`): accepted -> the part moved (1) if its centre was displaced
by more than `move_threshold` (3 cm), else still (0); no acceptable transform -> not seen (-1).

Deviations from the paper, each switchable in `TrackerConfig`:
- `segments`: a part holds only the points (and key points) of the smooth surface segment its
  centre lies on (`core.parts.segments`), so that parts do not straddle touching objects.
  None gives the paper's plain balls.
- Re-anchoring: after an accepted transform the part's centre is carried along by it and its
  key points are re-detected in the new view; a part that was not seen keeps its last key
  points and centre, so it can be found again later (the paper's Table I counts such losses).
- The "translation" of the transform is taken as the displacement of the part's centre (the
  origin of its local frame), which does not depend on where the robot frame's origin is.
- Segment fits (`segment_fit`): a part whose own RANSAC fit failed (too few key points, or
  too few matched after its object turned) reads its movement off one fit of all key points
  of the surface segment it was on at the previous observation, with the same RANSAC rules
  and 3 cm threshold. A part has few key points; its segment (a face of one object) has many.
- Re-finding (`refind`): a part lost before the previous observation is matched against the
  key points of the whole scene, not only near where it was last, so that it is found again
  wherever its object went meanwhile (found after a loss and displaced = "not seen" this
  step, as when it was moved is not known).
- A growing model (`model_steps`, default 3): a part keeps the key points of its last few
  observations, carried along by its fits, so that a side seen before is recognised when the
  object turns it back into view (the paper keeps the latest only). `model_fallback` tries
  the older ones only after the latest key points and the segment's fit failed; measured on
  8 scenes it was no better (more false movement), so all are matched at once by default.
- Carried along (`carry_lost`): a part still not found moves with the found parts of its
  segment, but not with a single one when the segment as a whole was not found.
- Surfaces (`still_check`): a part keeps its surface points and colours from when it was last
  found. No fit found it, but that surface is where it was, colours and all: seen still.
  Else each fit found nearby proposes where it went; a few ICP steps refine the proposal and
  the same surface-and-colour test accepts it (moved if displaced > 3 cm). Key points fail
  when an object turns its print to a grazing angle; the surface still shows where it is.
  On `nudge bench pipeline` (15 scenes) this cut part losses from 4.5% to 3.8% per step.
- One motion, one decision (`motion_consensus`): a part whose fit is the same rigid motion
  as a part that moved moved too, so an object turned about one end is not cut in two by the
  per-part 3 cm threshold.
- Plain objects (`surface_fit`, `core.parts.surface_fit`): a part no rule above found is
  found by registering, by point-to-plane ICP, the surface segment it was on (else its own
  kept surface) on the current cloud, from where it was, where nearby fits went and where
  nearby segments of its colour are; accepted by the key point fit's inlier rule on its
  surface points (landing on a current point of their colour) unless a distinct
  registration explains nearly as many. With it a part needs no key points to be born, and
  the surface check of key point fits counts colours too (on a plain object the few key
  points sit on its outline, where a fit can carry a part onto the neighbour it touches).

Everything here is arrays in, arrays out: views with images, depth, intrinsics and poses.
"""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from core.parts.cloud import Cloud, View, fuse
from core.parts.keypoints import Keypoints, detect, match
from core.parts.ransac import RigidFit, fit_rigid, ransac_rigid, rotation_degrees
from core.parts.segments import SegmentConfig, segment
from core.parts.surface_fit import SurfaceFitConfig, Target, fit_surface, yaw_starts
from core.parts.surface_fit import inliers as surface_inliers

_NO_SURFACE = (np.zeros((0, 3)), np.zeros((0, 3), np.uint8))


@dataclass(frozen=True)
class TrackerConfig:
    """Settings of the part tracker (metres unless stated).

    Attributes:
        radius: part radius r (the paper: 6 cm).
        grid: spacing of the grid of part centres; None = radius.
        min_part_points: fewest cloud points (voxels) of one segment in a grid cell for a part.
        move_threshold: centre displacement above which a part moved (the paper: 3 cm).
        move_rotation: degrees; a part whose accepted transform turns it by more than this
            also moved, however little its centre was displaced (0: off, as the paper, which
            tried a rotation criterion without gain). An object pushed off-centre turns about
            a point near the rod; its parts there move less than 3 cm, and the displacement
            rule calls them still while the rest of the object moved. A turn counts only
            if the part's kept surface is no longer where it was. On `nudge bench pipeline`
            (15 scenes, r = 6 cm) after 15 pushes: 0.79 -> 0.89, with the simulator's true
            movement 0.83 -> 0.93. 5 degrees was better early (push 5: 0.84 against 0.80)
            but saw a box nudged by 4.6 degrees moving (its fits said 5.1-5.8).
        turn_support: a turn counts (`move_rotation`) only when the fit that turned the part
            rests on at least this many key-point inliers: its own fit's, its segment fit's,
            or, for a part re-found where a nearby fit says it went, that fit's. A surface fit
            (plain objects, no key points) always counts. 0 (default): every turn counts. The
            rotation of a fit on 10-16 key points is noisy by 5-12 degrees: in scene 14 of
            `nudge bench pipeline --seed 0` a tissue box nudged by 2 cm and 5 degrees (its
            top's fits on 150-270 inliers said 4.6-5.7) had its side faces' parts "turned" by
            10.5-17 degrees and so moved, the rest still, and the sampler cut it in two for
            six pushes; at 20 those parts are still. Not the default: on the tune scenes
            (`--seed 1`, 15 x 15) it changed nothing beyond the noise (gibbs after 15 pushes
            0.886 -> 0.877, after 9 0.889 -> 0.881; false movement 5.4% -> 5.2%, missed
            1.2% -> 1.5%).
        ransac_iterations, inlier_threshold, min_inliers, inlier_fraction: RANSAC (Sec. III-B:
            100 iterations, accept at >= max(6, 1/4 of the matches)).
        ratio: Lowe's ratio for descriptor matching.
        table_height, table_margin: the table plane z and the band above it that is dropped.
        voxel: fused cloud resolution.
        segments: surface segmentation that keeps parts off neighbouring objects; None for
            the paper's plain balls.
        contrast_threshold: SIFT contrast threshold (OpenCV's default is 0.04).
        visible_distance: a part is visible in a cloud that has a point this close to its
            centre.
        search_radius: how far from its last place a part's key points are looked for.
        carry_lost: carry a part that was not seen along with the found parts of its surface
            segment (its observation stays "not seen").
        min_part_keypoints: fewest key points for a new part (fewer could never satisfy
            RANSAC's six inliers reliably; such a part would only ever be "not seen").
        segment_fit: a part whose own fit failed reads its movement off one RANSAC fit of
            all key points of the surface segment it was on at the previous observation.
        refind: a part lost before the previous observation is looked for among all key
            points of the scene, not only within `search_radius` of where it was.
        model_steps: a part's key point model holds what was seen of it in its last
            `model_steps` observations (1: the latest only, as the paper).
        model_fallback: match the older key points of the model only when neither the
            latest nor the segment's fit found the part (False: all of them at once).
        surface_check: an accepted fit must also carry at least this share of the part's
            previous surface points onto the observed surface (within `inlier_threshold`);
            else it is rejected (the part is not seen). 0 turns the check off. At 0.4,
            on `nudge bench pipeline` (15 scenes): drift > 3 cm of the parts found at the
            end 6.4% -> 4.7%, false movement 1.5% -> 1.1%, losses 3.8% -> 3.4%.
        still_check: a part no fit found now is seen still (0) when its kept surface is
            where it was: at least `still_share` of its points have a current point within
            `still_distance` whose colour differs by at most `still_colour` (mean absolute
            RGB difference, 0-255); else it is looked for where nearby fits say it went.
        surface_fit: the geometric fallback for plain objects (`core.parts.surface_fit`): a
            part no other rule found is found by registering, by point-to-plane ICP, the
            surface segment it was on at the previous observation (else its own kept
            surface) on the current cloud, started from where nearby fits and nearby
            segments of its colour say it went, turned by 0 and +-`surface_fit_yaw` degrees;
            accepted as a key point fit is (at least max(`min_inliers`,
            `surface_fit_fraction` of its points) land on a current point of their colour,
            within `inlier_threshold` and `still_colour`), unless a distinct registration
            explains nearly as many. A new part then needs no key points
            (`min_part_keypoints` applies only without the fallback), and `surface_check`
            counts only points that land on a current point of their colour.
        surface_fit_fraction, surface_fit_yaw: see `surface_fit`.
        anchor_by_surface: a part found now is re-anchored on the current surface segment
            that most of its kept surface, carried by its fit, lands on (within
            `inlier_threshold`; at least `surface_check` of it must land), not on the segment
            of the cloud point nearest its centre.
            A part's centre is the centroid of a patch, often at an object's edge; carried
            there, the nearest point may be on the object it touches, and the part moved to
            that object for good (a book's part re-anchored on the sponge beside it after a
            60-inlier fit). Without a landing surface, the nearest point decides as before.
            Chosen on `nudge bench pipeline --seed 1` (15 x 15 random pushes): gibbs after
            12 / 15 pushes 0.871 / 0.886 -> 0.890 / 0.904, its smallest lead over pairwise
            from push 3 on +0.022 -> +0.046; false / missed movement 5.4% / 1.2% -> 4.5% /
            0.6%; objects seen partly moved in a push, not so in the truth, 99 -> 58 of 884.
        motion_consensus: parts whose accepted transforms are one rigid motion (turned alike
            to within `consensus_rotation` degrees, agreeing on the part's centre to within
            `inlier_threshold`) are moved together when one of them moved by the rules above
            (`PartTracker._motion_consensus`); the simulator's truth applies the same rule per
            body.
    """

    radius: float = 0.06
    grid: float | None = None
    min_part_points: int = 40
    move_threshold: float = 0.03
    move_rotation: float = 10.0
    turn_support: int = 0
    ransac_iterations: int = 100
    inlier_threshold: float = 0.01
    min_inliers: int = 6
    inlier_fraction: float = 0.25
    ratio: float = 0.8
    table_height: float = 0.0
    table_margin: float = 0.006
    voxel: float = 0.004
    segments: SegmentConfig | None = field(default_factory=SegmentConfig)
    contrast_threshold: float = 0.03
    visible_distance: float = 0.015
    search_radius: float = 0.15
    min_part_keypoints: int = 12
    carry_lost: bool = True
    segment_fit: bool = True
    refind: bool = True
    model_steps: int = 3
    model_fallback: bool = False
    surface_check: float = 0.4
    still_check: bool = True
    still_distance: float = 0.006
    still_share: float = 0.8
    still_colour: float = 40.0
    surface_fit: bool = True
    surface_fit_fraction: float = 0.6
    surface_fit_yaw: float = 25.0
    motion_consensus: bool = True
    consensus_rotation: float = 3.0
    anchor_by_surface: bool = True

    def __post_init__(self) -> None:
        if not self.radius > 0 or (self.grid is not None and not self.grid > 0):
            raise ValueError("part radius and grid spacing must be positive")
        if not self.move_threshold > 0 or not self.inlier_threshold > 0:
            raise ValueError("move_threshold and inlier_threshold must be positive")
        if not 0 <= self.move_rotation < 180:
            raise ValueError("move_rotation must be in [0, 180) degrees (0 = off)")
        if not (isinstance(self.turn_support, int) and self.turn_support >= 0):
            raise ValueError("turn_support must be a whole number >= 0")
        if self.ransac_iterations < 1 or self.min_inliers < 3:
            raise ValueError("RANSAC needs >= 1 iteration and >= 3 inliers")
        if self.model_steps < 1:
            raise ValueError("model_steps must be >= 1")
        if not 0 <= self.consensus_rotation < 90:
            raise ValueError("consensus_rotation must be in [0, 90) degrees")
        if not 0 < self.surface_fit_fraction <= 1 or not 0 <= self.surface_fit_yaw < 90:
            raise ValueError("surface_fit_fraction must be in (0, 1] and surface_fit_yaw in "
                             "[0, 90) degrees")

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "segments"}
        d["segments"] = None if self.segments is None else vars(self.segments)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrackerConfig:
        d = dict(d)
        if "surface_fit" not in d:
            # settings saved before the geometric fallback existed: as they tracked then
            d["surface_fit"] = False
        if "motion_consensus" not in d:
            d["motion_consensus"] = False  # saved before parts decided together
        if "anchor_by_surface" not in d:
            d["anchor_by_surface"] = False  # saved before parts were anchored by their surface
        seg = d.pop("segments", {})
        return cls(**d, segments=None if seg is None else SegmentConfig(**seg))


@dataclass(frozen=True, eq=False)
class Perception:
    """One observation as perception sees it (diagnostics beside the tracker's state).

    Attributes:
        cloud: the fused cloud. segments: (M,) segment per cloud point.
        keypoints: all key points. members: per part, indices into the cloud of its points
            in this observation (empty when the part is not visible).
    """

    cloud: Cloud
    segments: np.ndarray
    keypoints: Keypoints
    members: list[np.ndarray]


@dataclass(frozen=True, eq=False)
class StepResult:
    """What one observation changed.

    Attributes:
        observed: (N,) int8 over all parts now (new ones last): 1 moved, 0 still, -1 not
            seen or born now.
        n_new: parts born in this observation.
        displacement: (N,) metres the part centre moved by the accepted transform, NaN where
            none.
        rotation: (N,) degrees the accepted transform turned the part by, NaN where none.
        n_matches, n_inliers: (N,) per part.
    """

    observed: np.ndarray
    n_new: int
    displacement: np.ndarray
    rotation: np.ndarray
    n_matches: np.ndarray
    n_inliers: np.ndarray


class PartTracker:
    """The parts of a scene and their key points, updated observation by observation.

    State (read-only for callers): `centres` (N, 3) current centre, `positions` (N, 3) centre
    where first seen, `normals` (N, 3), `born` (N,) int, `n_steps` pushes seen, `found` (N,)
    bool found in the latest observation (a push's or a rescan's), and per part its key
    points. `last` holds the latest `Perception` (diagnostics).
    """

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = config or TrackerConfig()
        self.centres = np.zeros((0, 3))
        self.positions = np.zeros((0, 3))
        self.normals = np.zeros((0, 3))
        self.born = np.zeros(0, np.int64)
        self.last_seen = np.zeros(0, np.int64)  # step count when last confirmed
        # found in the latest observation, a push's or a rescan's (a rescan keeps the step
        # count, so `last_seen == n_steps` would still hold for a part it did not find)
        self.found = np.zeros(0, bool)
        self.part_segment = np.zeros(0, np.int64)  # segment in the last perception, -1 hidden
        self.n_steps = 0
        self.part_keypoints: list[Keypoints] = []
        self.part_kp_step: list[np.ndarray] = []  # per part key point: step it was seen at
        # Per part its surface when last found (points (<= 200, 3) carried along by its fits,
        # and their colours), for seeing it still where no fit found it.
        self.part_surface: list[tuple[np.ndarray, np.ndarray]] = []
        self.last: Perception | None = None
        self._tree: cKDTree | None = None
        self._cloud: Cloud | None = None
        # key-point inliers behind each accepted move's turn this step (None: a surface fit)
        self._support: dict[int, int | None] = {}
        # The previous observation's key points and their surface segments (segment fits).
        self._prev_kps: Keypoints | None = None
        self._prev_kp_seg = np.zeros(0, np.int64)

    @property
    def n_parts(self) -> int:
        return int(self.centres.shape[0])

    # ------------------------------------------------------------------ public steps

    def first(self, views: list[View] | tuple[View, ...]) -> StepResult:
        """The first observation: cut the cloud into parts. ValueError if it already has."""
        if self.n_parts:
            raise ValueError("the tracker already has parts; use step()")
        return self._observe(views, rng=None, pushed=False)

    def step(self, views: list[View] | tuple[View, ...], rng: np.random.Generator,
             *, pushed: bool = True) -> StepResult:
        """An observation after a push (`pushed`) or after the scene changed by hand
        (`pushed=False`: the parts are searched for again, but the step count stays)."""
        return self._observe(views, rng=rng, pushed=pushed)

    def look(self, views: list[View] | tuple[View, ...]) -> Perception:
        """Perceive the views and show where the parts are in them (`last`), without tracking
        or changing the parts (e.g. after restoring a saved state)."""
        cloud, seg, kps, _ = self._perceive(views)
        self._tree = cKDTree(cloud.points) if len(cloud) else None
        found = [self._members(cloud, seg, c) for c in self.centres]
        members = [m for m, _ in found]
        self.part_segment = np.array([s for _, s in found], np.int64).reshape(-1)
        self.last = Perception(cloud, seg, kps, members)
        return self.last

    # ------------------------------------------------------------------ internals

    def _perceive(self, views: list[View] | tuple[View, ...]) -> tuple[Cloud, np.ndarray,
                                                                       Keypoints, np.ndarray]:
        cfg = self.config
        cloud = fuse(views, table_height=cfg.table_height, table_margin=cfg.table_margin,
                     voxel=cfg.voxel)
        seg = (segment(cloud, cfg.segments) if cfg.segments is not None
               else np.zeros(len(cloud), np.int64))
        kps = detect(views, table_height=cfg.table_height, table_margin=cfg.table_margin,
                     contrast_threshold=cfg.contrast_threshold)
        kp_seg = np.full(len(kps), -1, np.int64)
        if len(cloud) and len(kps):
            d, idx = cKDTree(cloud.points).query(kps.points)
            near = d < 2 * cfg.voxel + 0.005
            kp_seg[near] = seg[idx[near]]
        return cloud, seg, kps, kp_seg

    def _observe(self, views: list[View] | tuple[View, ...], rng: np.random.Generator | None,
                 pushed: bool) -> StepResult:
        cfg = self.config
        cloud, seg, kps, kp_seg = self._perceive(views)
        self._tree = cKDTree(cloud.points) if len(cloud) else None
        self._cloud = cloud
        n_old = self.n_parts
        if pushed and n_old:
            self.n_steps += 1
        observed = np.full(n_old, -1, np.int8)
        disp = np.full(n_old, np.nan)
        n_match = np.zeros(n_old, np.int64)
        n_inl = np.zeros(n_old, np.int64)
        confirmed = np.zeros(n_old, bool)
        prev_segment = self.part_segment.copy()
        centres_before = self.centres[:n_old].copy()
        moves: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._support = {}
        unfound: set[int] = set()
        if n_old and rng is not None and len(kps):
            kp_tree = cKDTree(kps.points)
            recent = self.last_seen >= self.n_steps - 1
            steps = [self.part_kp_step[i] for i in range(n_old)]
            # 1. Each part by its key points (the paper's tracking; with `model_fallback`
            # by the latest only).
            for i in range(n_old):
                pk = self.part_keypoints[i]
                if cfg.model_fallback and len(steps[i]):
                    pk = pk.take(np.flatnonzero(steps[i] == steps[i].max()))
                self._track_part(i, pk, kps, kp_tree,
                                 bool(recent[i]), rng, observed, disp, n_match, n_inl,
                                 moves, confirmed)
            # 2. Parts not found read off their segment's fit.
            if (cfg.segment_fit and cfg.segments is not None and self._prev_kps is not None):
                unfound = self._segment_fits(kps, rng, confirmed, prev_segment, moves,
                                             observed, disp, n_match, n_inl)
            # 3. Parts still not found by everything their model holds (a growing model is a
            # fallback: its older key points are where stale matches come from).
            if cfg.model_steps > 1 and cfg.model_fallback:
                for i in np.flatnonzero(~confirmed):
                    if len(steps[i]) and steps[i].min() < steps[i].max():
                        self._track_part(int(i), self.part_keypoints[i], kps, kp_tree,
                                         bool(recent[i]), rng, observed, disp, n_match,
                                         n_inl, moves, confirmed)
        if cfg.still_check and n_old:
            self._still_parts(cloud, confirmed, observed, disp)
            if rng is not None:
                self._surface_refind(cloud, confirmed, observed, disp, moves)
        if cfg.surface_fit and n_old and rng is not None and np.any(~confirmed):
            self._surface_fits(cloud, seg, confirmed, prev_segment, observed, disp, moves)
        if cfg.motion_consensus and moves:
            self._motion_consensus(observed, centres_before, moves)
        if self.config.carry_lost and cfg.segments is not None and moves:
            confirmed |= self._carry_lost(confirmed, prev_segment, moves, unfound)
        self.found = confirmed.copy()
        self._prev_kps, self._prev_kp_seg = kps, kp_seg
        if not pushed:
            # After a change by hand nothing is "seen moving": the observation only re-finds
            # the parts (and births new ones).
            observed[:] = -1
        members = self._reanchor(cloud, seg, kps, kp_seg,
                                 np.flatnonzero(confirmed))
        n_new = self._birth(cloud, seg, kps, kp_seg, members)
        observed = np.r_[observed, np.full(n_new, -1, np.int8)]
        members_all = [members.get(i, np.zeros(0, np.int64)) for i in range(self.n_parts)]
        # Visible parts that were not re-anchored still show their current points.
        for i in range(self.n_parts):
            if i not in members:
                members_all[i], self.part_segment[i] = self._members(cloud, seg,
                                                                     self.centres[i])
        self.last = Perception(cloud, seg, kps, members_all)
        pad = np.zeros(n_new, np.int64)
        rot = np.where(disp == 0.0, 0.0, np.nan)  # seen still by the surface check
        for i, (R, _) in moves.items():
            if i < n_old:
                rot[i] = rotation_degrees(R)
        return StepResult(observed, n_new, np.r_[disp, np.full(n_new, np.nan)],
                          np.r_[rot, np.full(n_new, np.nan)],
                          np.r_[n_match, pad], np.r_[n_inl, pad])

    def _moved(self, i: int, displacement: float, R: np.ndarray,
               support: int | None = None) -> bool:
        """The moved/still decision of part i's accepted transform: the centre displaced by
        more than `move_threshold` (the paper), or the part turned by more than
        `move_rotation` while its kept surface is no longer where it was (the rotation of a
        fit on a few key points is noisy by a few degrees; a part that did not move is still
        there, print and all) and the fit rests on at least `turn_support` key-point inliers
        (`support`; None: a surface fit, which always counts)."""
        cfg = self.config
        if displacement > cfg.move_threshold:
            return True
        if not cfg.move_rotation > 0 or rotation_degrees(R) <= cfg.move_rotation:
            return False
        if support is not None and support < cfg.turn_support:
            return False
        pts, rgb = self.part_surface[i]
        return len(pts) < 10 or not self._surface_there(self._cloud, pts, rgb)

    def _motion_consensus(self, observed: np.ndarray, centres_before: np.ndarray,
                          moves: dict[int, tuple[np.ndarray, np.ndarray]]) -> None:
        """Parts of one rigid motion decide together: a part seen still whose accepted
        transform is the transform of a part seen moved (turned alike to within
        `consensus_rotation` degrees, and that part's transform puts this part's centre within
        `inlier_threshold` of where its own puts it) is seen moved too, and so on from the
        parts that joined (a fit on a few key points turns by a few degrees of noise, so a
        part beside the pivot may agree with its neighbours only).

        The paper thresholds each part's displacement on its own, so an object that turns
        about a point near one end has parts beside the pivot "still" and the rest "moved" in
        the same push (on `nudge bench pipeline` a box turned by 9.9 degrees gave 9 of its 23
        parts still): the model, in which an object moves or not, then cuts it in two. A still
        neighbour cannot join: the identity agrees with a motion that moved a part by 3 cm
        only at distances beyond any tabletop object (3 degrees: 0.4 m). Updates `observed`
        in place."""
        cfg = self.config
        front = [j for j in moves if observed[j] == 1]
        waiting = [i for i in moves if observed[i] == 0]
        # to closure: a part that joins carries its own transform to the next ones
        while front and waiting:
            joined = []
            for i in waiting:
                R_i, t_i = moves[i]
                c = centres_before[i]
                own = R_i @ c + t_i
                if any(rotation_degrees(moves[j][0] @ R_i.T) <= cfg.consensus_rotation
                       and np.linalg.norm(moves[j][0] @ c + moves[j][1] - own)
                       <= cfg.inlier_threshold for j in front):
                    observed[i] = 1
                    joined.append(i)
            waiting = [i for i in waiting if observed[i] == 0]
            front = joined

    def _track_part(self, i: int, pk: Keypoints, kps: Keypoints, kp_tree: cKDTree,
                    recent: bool, rng: np.random.Generator, observed: np.ndarray,
                    disp: np.ndarray, n_match: np.ndarray, n_inl: np.ndarray,
                    moves: dict[int, tuple[np.ndarray, np.ndarray]],
                    confirmed: np.ndarray) -> None:
        """Match part i's key points `pk` near it (and, lost before the previous observation,
        in the whole scene), fit by RANSAC (Sec. III-B); if accepted, decide moved/still and
        carry the part. Updates the arrays and `moves` in place."""
        cfg = self.config
        if len(pk) < cfg.min_inliers:
            return
        pairs = self._match_part(pk, kps, kp_tree, self.centres[i])
        n_match[i] = max(n_match[i], len(pairs))
        fit = self._ransac(pk.points, kps.points, pairs, rng)
        if fit is None and cfg.refind and not recent:
            # Lost for more than a step: its object may have gone anywhere since.
            pairs = self._match_part(pk, kps, None, self.centres[i])
            n_match[i] = max(n_match[i], len(pairs))
            fit = self._ransac(pk.points, kps.points, pairs, rng)
        if fit is None:
            return
        inl = pairs[fit.inliers]
        R_ls, t_ls = fit_rigid(pk.points[inl[:, 0]], kps.points[inl[:, 1]])
        if not self._surface_agrees([i], R_ls, t_ls):
            return
        n_inl[i] = fit.n_inliers
        c_new = fit.apply(self.centres[i])  # the paper's transform
        disp[i] = float(np.linalg.norm(c_new - self.centres[i]))
        observed[i] = 1 if self._moved(int(i), disp[i], R_ls, fit.n_inliers) else 0
        if observed[i] == 1 and not recent:
            # Found again after being lost: it moved, but not necessarily now.
            observed[i] = -1
        self.last_seen[i] = self.n_steps
        # The part is carried along by the least-squares fit on the inliers (steadier than a
        # 3-point sample; the moved/still decision above is the paper's).
        self._carry(i, R_ls, t_ls)
        moves[i] = (R_ls, t_ls)
        self._support[i] = fit.n_inliers
        confirmed[i] = True

    def _ransac(self, P: np.ndarray, Q: np.ndarray, pairs: np.ndarray,
                rng: np.random.Generator) -> RigidFit | None:
        """Sec. III-B's RANSAC on the matches `pairs` (K, 2) of P (., 3) to Q (., 3)."""
        cfg = self.config
        if len(pairs) < cfg.min_inliers:
            return None
        return ransac_rigid(P[pairs[:, 0]], Q[pairs[:, 1]], rng,
                            iterations=cfg.ransac_iterations, threshold=cfg.inlier_threshold,
                            min_inliers=cfg.min_inliers, inlier_fraction=cfg.inlier_fraction)

    def _segment_fits(self, kps: Keypoints, rng: np.random.Generator, confirmed: np.ndarray,
                      prev_segment: np.ndarray, moves: dict[int, tuple[np.ndarray, np.ndarray]],
                      observed: np.ndarray, disp: np.ndarray, n_match: np.ndarray,
                      n_inl: np.ndarray) -> set[int]:
        """Parts whose own fit failed, read off one fit of their whole surface segment.

        The key points of segment S at the previous observation (all of them, not only those
        within r of one centre) are matched to the current ones and fitted with the same
        RANSAC; an accepted fit moves every unconfirmed part that was on S then, and its
        movement is decided as for a part's own fit (centre displacement > 3 cm). Segments
        do not cross objects, so the fit is the object's (or one face's). Only parts seen at
        the previous observation take part: the segment of a part lost earlier is not known.
        Updates the arrays and `moves` in place; returns the segments whose fit failed."""
        cfg = self.config
        prev = self._prev_kps
        assert prev is not None
        recent = self.last_seen >= self.n_steps - 1
        todo = np.flatnonzero(~confirmed & (prev_segment[: len(confirmed)] >= 0)
                              & recent[: len(confirmed)])
        unfound: set[int] = set()
        for s in np.unique(prev_segment[todo]):
            sk = np.flatnonzero(self._prev_kp_seg == s)
            if len(sk) < cfg.min_inliers:
                continue
            seg_kps = prev.take(sk)
            pairs = self._match_part(seg_kps, kps, None, seg_kps.points.mean(axis=0))
            fit = self._ransac(seg_kps.points, kps.points, pairs, rng)
            if fit is None:
                unfound.add(int(s))
                continue
            inl = pairs[fit.inliers]
            R_ls, t_ls = fit_rigid(seg_kps.points[inl[:, 0]], kps.points[inl[:, 1]])
            on_s = todo[prev_segment[todo] == s]
            if not self._surface_agrees(on_s, R_ls, t_ls):
                unfound.add(int(s))
                continue
            for i in on_s:
                c_new = fit.apply(self.centres[i])
                disp[i] = float(np.linalg.norm(c_new - self.centres[i]))
                observed[i] = 1 if self._moved(int(i), disp[i], R_ls, fit.n_inliers) else 0
                n_match[i], n_inl[i] = len(pairs), fit.n_inliers
                self.last_seen[i] = self.n_steps
                self._carry(int(i), R_ls, t_ls)
                moves[int(i)] = (R_ls, t_ls)
                self._support[int(i)] = fit.n_inliers
                confirmed[i] = True
        return unfound

    def _surface_there(self, cloud: Cloud, pts: np.ndarray, rgb: np.ndarray) -> bool:
        """Whether a kept surface (points (K, 3) where it is supposed to be now, colours) is
        on the current cloud: at least `still_share` of its points have a current point
        within `still_distance` whose colour differs by at most `still_colour`."""
        cfg = self.config
        tree = self._tree
        if tree is None or len(pts) < 10:
            return False
        d, j = tree.query(pts, distance_upper_bound=cfg.still_distance)
        near = np.isfinite(d)
        if near.mean() < cfg.still_share:
            return False
        diff = np.abs(rgb[near].astype(np.int16) - cloud.rgb[j[near]].astype(np.int16))
        return bool(np.count_nonzero(diff.mean(axis=1) <= cfg.still_colour)
                    >= cfg.still_share * len(pts))

    def _still_parts(self, cloud: Cloud, confirmed: np.ndarray, observed: np.ndarray,
                     disp: np.ndarray) -> None:
        """Parts no fit found that are plainly where they were: seen still.

        A part that has too few key points matched (a face seen at a grazing angle, a print
        with few corners, matches lost to the ratio test) is still seen if its surface is
        still there: its points lie on the current cloud and keep their colours. Geometry
        alone would not do (a box slid along its own face, a ball turned in place); the print
        would not be where it was then. The surface is the one kept when the part was last
        found, carried along by its fits (a part lost for a while and found where it was did
        not move meanwhile, so it is still now as well).
        Updates the arrays in place (observed 0, displacement 0)."""
        for i in np.flatnonzero(~confirmed):
            pts, rgb = self.part_surface[int(i)]
            if not self._surface_there(cloud, pts, rgb):
                continue
            observed[i] = 0
            disp[i] = 0.0
            self.last_seen[i] = self.n_steps
            confirmed[i] = True

    def _icp(self, cloud: Cloud, pts: np.ndarray, R: np.ndarray, t: np.ndarray, *,
             gate: float, steps: int = 5) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) refined by point-to-point ICP of `pts` (K, 3) on the current cloud, with
        correspondences within `gate` metres."""
        tree = self._tree
        if tree is None:
            return R, t
        for _ in range(steps):
            q = pts @ R.T + t
            d, k = tree.query(q, distance_upper_bound=gate)
            ok = np.isfinite(d)
            if ok.sum() < 10:
                break
            dR, dt = fit_rigid(q[ok], cloud.points[k[ok]])
            R, t = dR @ R, dR @ t + dt
        return R, t

    def _surface_refind(self, cloud: Cloud, confirmed: np.ndarray, observed: np.ndarray,
                        disp: np.ndarray, moves: dict[int, tuple[np.ndarray, np.ndarray]]
                        ) -> None:
        """Parts no fit found, looked for by their kept surface where a nearby fit says.

        An object that turned under the push shows its parts' print from a new angle, where
        SIFT no longer matches; but a part on it that was found gives the object's motion.
        Each fit found now within `search_radius` of the part proposes where its surface
        went; a few ICP steps refine each proposal on the current cloud, and the part is
        found if its surface is then there, colours and all (`_surface_there`). A wrong
        object's motion leaves the print elsewhere and is rejected. Found and displaced by
        more than `move_threshold`: moved if it was found at the previous observation, else
        not seen (when it moved is not known). Updates the arrays in place."""
        cfg = self.config
        if not moves or self._tree is None:
            return
        movers = np.array(list(moves), np.int64)
        recent = self.last_seen >= self.n_steps - 1
        for i in np.flatnonzero(~confirmed):
            pts, rgb = self.part_surface[int(i)]
            if len(pts) < 10:
                continue
            c = self.centres[i]
            near = movers[np.linalg.norm(self.centres[movers] - c, axis=1)
                          <= cfg.search_radius]
            seen_at: set[tuple[int, int, int]] = set()
            for j in near:
                R, t = moves[int(j)]
                key = tuple(np.round((R @ c + t) / 0.01).astype(int))
                if key in seen_at:
                    continue  # the same proposal as another fit's
                seen_at.add(key)
                R, t = self._icp(cloud, pts, R, t, gate=0.02)
                if not self._surface_there(cloud, pts @ R.T + t, rgb):
                    continue
                c_new = R @ c + t
                disp[i] = float(np.linalg.norm(c_new - c))
                # the turn is the proposing fit's, refined: as well supported as that fit
                moved = self._moved(int(i), disp[i], R, self._support.get(int(j)))
                observed[i] = (1 if recent[i] else -1) if moved else 0
                self.last_seen[i] = self.n_steps
                self._carry(int(i), R, t)
                moves[int(i)] = (R, t)
                self._support[int(i)] = self._support.get(int(j))
                confirmed[i] = True
                break

    def _surface_fit_config(self) -> SurfaceFitConfig:
        cfg = self.config
        return SurfaceFitConfig(threshold=cfg.inlier_threshold, colour=cfg.still_colour,
                                min_inliers=cfg.min_inliers,
                                inlier_fraction=cfg.surface_fit_fraction)

    def _surface_fits(self, cloud: Cloud, seg: np.ndarray, confirmed: np.ndarray,
                      prev_segment: np.ndarray, observed: np.ndarray, disp: np.ndarray,
                      moves: dict[int, tuple[np.ndarray, np.ndarray]]) -> None:
        """The geometric fallback (`surface_fit`): parts no other rule found, by registering
        a kept surface on the current cloud (`core.parts.surface_fit.fit_surface`).

        First per surface segment of the previous observation that carried unfound parts
        found then: all of that segment's points (a face or a whole plain object gives ICP
        more shape to hold on to than one part's ball); an accepted fit moves each of them.
        Then the parts still unfound are looked for where these fits say
        (`_surface_refind`), and last each by its own kept surface. Starting guesses: where it
        was; the motion of every fit found now within `search_radius`; and the shift of the
        centroid onto each current segment within `search_radius` whose mean colour is
        within `still_colour` of the surface's; each turned by 0 and +-`surface_fit_yaw`
        about the vertical through the surface's centroid. Found and displaced by more than
        `move_threshold` (or turned, `_moved`): moved if found at the previous observation,
        else not seen (when it moved is not known). Updates the arrays in place."""
        cfg = self.config
        if self._tree is None or len(cloud) == 0:
            return
        fcfg = self._surface_fit_config()
        target = Target.of(cloud.points, cloud.normals, cloud.rgb, self._tree)
        n_seg = int(seg.max()) + 1 if len(seg) else 0
        counts = np.bincount(seg, minlength=n_seg).astype(float)
        seg_c = np.stack([np.bincount(seg, cloud.points[:, k], n_seg) for k in range(3)], 1)
        seg_rgb = np.stack([np.bincount(seg, cloud.rgb[:, k].astype(float), n_seg)
                            for k in range(3)], 1)
        big = counts >= max(cfg.min_part_points // 2, 10)
        seg_c = seg_c / np.maximum(counts, 1)[:, None]
        seg_rgb = seg_rgb / np.maximum(counts, 1)[:, None]
        yaws = (0.0,) if not cfg.surface_fit_yaw > 0 else (0.0, cfg.surface_fit_yaw,
                                                           -cfg.surface_fit_yaw)
        recent = self.last_seen >= self.n_steps - 1

        def starts(pts: np.ndarray, rgb: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
            c = pts.mean(axis=0)
            colour = rgb.astype(float).mean(axis=0)
            shifts = [np.zeros(3)]
            near = (np.linalg.norm(seg_c[:, :2] - c[:2], axis=1) <= cfg.search_radius) & big
            near &= np.abs(seg_rgb - colour).mean(axis=1) <= cfg.still_colour
            for s in np.flatnonzero(near):
                shifts.append(seg_c[s] - c)
            out = yaw_starts(shifts, c, yaws)
            for j, (R, t) in moves.items():
                if np.linalg.norm(self.centres[j] - c) <= cfg.search_radius:
                    out.append((R, t))
            return out

        def found(i: int, R: np.ndarray, t: np.ndarray) -> None:
            c_new = R @ self.centres[i] + t
            disp[i] = float(np.linalg.norm(c_new - self.centres[i]))
            moved = self._moved(i, disp[i], R)
            observed[i] = (1 if recent[i] else -1) if moved else 0
            self.last_seen[i] = self.n_steps
            self._carry(i, R, t)
            moves[i] = (R, t)
            self._support[i] = None
            confirmed[i] = True

        n_moves = len(moves)
        prev = self.last
        if prev is not None and cfg.segments is not None and len(prev.segments):
            todo = np.flatnonzero(~confirmed & (prev_segment[: len(confirmed)] >= 0)
                                  & recent[: len(confirmed)])
            for s in np.unique(prev_segment[todo]):
                on_s = np.flatnonzero(prev.segments == s)
                if len(on_s) < cfg.min_part_points:
                    continue
                pts, rgb = prev.cloud.points[on_s], prev.cloud.rgb[on_s]
                fit = fit_surface(pts, rgb, target, starts(pts, rgb), fcfg)
                if fit is None:
                    continue
                for i in todo[prev_segment[todo] == s]:
                    found(int(i), fit.R, fit.t)
        if cfg.still_check and len(moves) > n_moves:
            # The segments' fits are object motions too: a face of an object whose other
            # faces were found is looked for where they went (a lone flat face fits its own
            # plane in many places).
            self._surface_refind(cloud, confirmed, observed, disp, moves)
        for i in np.flatnonzero(~confirmed):
            pts, rgb = self.part_surface[int(i)]
            if len(pts) < 10:
                continue
            fit = fit_surface(pts, rgb, target, starts(pts, rgb), fcfg)
            if fit is not None:
                found(int(i), fit.R, fit.t)

    def _surface_agrees(self, parts: list[int] | np.ndarray, R: np.ndarray,
                        t: np.ndarray) -> bool:
        """Whether q = R p + t carries at least `surface_check` of the parts' kept surface
        points (from when each was last found) onto the current cloud (within
        `inlier_threshold`).

        Key points alone can agree on a wrong transform (a few matches on repeated print);
        the surface they lie on cannot follow it. True when the check is off or there is
        nothing to check."""
        cfg = self.config
        if not cfg.surface_check > 0 or self._tree is None:
            return True
        pts = [self.part_surface[int(i)][0] for i in parts]
        pts = np.concatenate(pts) if pts else np.zeros((0, 3))
        if len(pts) < 10:
            return True
        step = max(1, len(pts) // 400)
        pts = pts[::step]
        if cfg.surface_fit and self._cloud is not None:
            # with colours: on plain objects the few key points sit on their outlines,
            # where a fit may carry a part onto the neighbour it touches
            rgb = np.concatenate([self.part_surface[int(i)][1] for i in parts])[::step]
            target = Target.of(self._cloud.points, self._cloud.normals, self._cloud.rgb,
                               self._tree)
            ok = surface_inliers(pts, rgb, target, R, t, self._surface_fit_config())
            return float(np.mean(ok)) >= cfg.surface_check
        d, _ = self._tree.query(pts @ R.T + t, distance_upper_bound=cfg.inlier_threshold)
        return float(np.mean(np.isfinite(d))) >= cfg.surface_check

    def _carry(self, i: int, R: np.ndarray, t: np.ndarray) -> None:
        """Move part i (centre, normal and stored key points) by q = R p + t."""
        self.centres[i] = R @ self.centres[i] + t
        self.normals[i] = R @ self.normals[i]
        pk = self.part_keypoints[i]
        self.part_keypoints[i] = Keypoints(pk.points @ R.T + t, pk.descriptors, pk.view)
        pts, rgb = self.part_surface[i]
        self.part_surface[i] = (pts @ R.T + t, rgb)

    def _carry_lost(self, confirmed: np.ndarray, prev_segment: np.ndarray,
                    moves: dict[int, tuple[np.ndarray, np.ndarray]],
                    unfound: set[int] | frozenset[int] = frozenset()) -> np.ndarray:
        """Carry parts that were not seen along with the parts found on their surface segment.

        A part that was on segment S in the previous observation and is lost now moves with
        the parts of S that were found (segments do not cross objects), if they agree to
        within `inlier_threshold` on where its centre went. Its observation stays "not seen";
        only its pose (and so its key points) follow, so that it can be found again instead
        of staying behind where its object was. Not on a segment in `unfound` (its segment
        fit failed) with a single found part. Returns (N_old,) bool: carried parts."""
        cfg = self.config
        carried = np.zeros(len(confirmed), bool)
        # Only parts whose place was known at the previous observation: a part lost for
        # longer may sit where another object is now, and would be carried with that one.
        recent = self.last_seen >= self.n_steps - 1
        for i in np.flatnonzero(~confirmed & (prev_segment >= 0) & recent[: len(confirmed)]):
            mates = [j for j in moves if prev_segment[j] == prev_segment[i]]
            if not mates or (len(mates) == 1 and int(prev_segment[i]) in unfound):
                # One part's fit on a segment that as a whole was not found is too weak to
                # carry others with (a false fit would drag them onto another object).
                continue
            pred = np.array([moves[j][0] @ self.centres[i] + moves[j][1] for j in mates])
            mid = np.median(pred, axis=0)
            if np.max(np.linalg.norm(pred - mid, axis=1)) > cfg.inlier_threshold:
                continue  # the mates disagree: not one rigid surface
            k = mates[int(np.argmin(np.linalg.norm(pred - mid, axis=1)))]
            self._carry(int(i), *moves[k])
            self.last_seen[i] = self.n_steps
            carried[i] = True
        return carried

    def _match_part(self, pk: Keypoints, kps: Keypoints, kp_tree: cKDTree | None,
                    centre: np.ndarray) -> np.ndarray:
        """(K, 2) matches (part key point, current key point) for one part.

        Only current key points within `search_radius` of the part (a push moves an object
        by centimetres, not across the table) compete, which keeps the ratio test from
        failing on repeated texture elsewhere in the scene (`kp_tree` None: all of them
        compete, for re-finding a part lost for longer). The ratio test runs per view: a
        point seen in several views has several near-identical descriptors, which would fail
        a test across all views."""
        cfg = self.config
        if kp_tree is None:  # the whole scene
            near = np.arange(len(kps))
        else:
            near = np.asarray(kp_tree.query_ball_point(centre, cfg.radius + cfg.search_radius),
                              np.int64)
        out = []
        for v in np.unique(kps.view[near]):
            in_v = near[kps.view[near] == v]
            pv = match(pk.descriptors, kps.descriptors[in_v], cfg.ratio)
            pv[:, 1] = in_v[pv[:, 1]]
            out.append(pv)
        return np.concatenate(out) if out else np.zeros((0, 2), np.int64)

    def _members(self, cloud: Cloud, seg: np.ndarray, centre: np.ndarray,
                 segment: int = -1) -> tuple[np.ndarray, int]:
        """Cloud indices of the part at `centre` (within r, on `segment` if it has points there,
        else on the segment of the point nearest the centre) and that segment (-1 when the part
        is not visible)."""
        cfg = self.config
        tree = self._tree
        if len(cloud) == 0 or tree is None:
            return np.zeros(0, np.int64), -1
        d, nearest = tree.query(centre)
        if d > cfg.visible_distance:
            return np.zeros(0, np.int64), -1
        idx = np.asarray(tree.query_ball_point(centre, cfg.radius), np.int64)
        s = int(seg[nearest])
        if segment >= 0 and np.any(seg[idx] == segment):
            s = segment
        if cfg.segments is not None:
            idx = idx[seg[idx] == s]
        return np.sort(idx), s

    def _reanchor(self, cloud: Cloud, seg: np.ndarray, kps: Keypoints, kp_seg: np.ndarray,
                  parts: np.ndarray) -> dict[int, np.ndarray]:
        cfg = self.config
        out: dict[int, np.ndarray] = {}
        for i in parts:
            idx, s = self._members(cloud, seg, self.centres[i],
                                   self._landing_segment(seg, int(i)))
            self.part_segment[i] = s
            if s < 0:
                continue
            out[int(i)] = idx
            keep = idx[:: max(1, len(idx) // 200)]
            self.part_surface[i] = (cloud.points[keep], cloud.rgb[keep])
            kp_idx = self._kp_members(kps, kp_seg, self.centres[i], s)
            if len(kp_idx) >= cfg.min_inliers:
                new = kps.take(kp_idx)
                step = np.full(len(new), self.n_steps, np.int64)
                if cfg.model_steps > 1:
                    # A growing model: what was seen of the part from other sides (carried
                    # along by its fits) stays matchable when it turns back to them.
                    keep = self.part_kp_step[i] > self.n_steps - cfg.model_steps
                    keep &= self.part_kp_step[i] < self.n_steps
                    old = self.part_keypoints[i].take(np.flatnonzero(keep))
                    new = Keypoints(np.r_[new.points, old.points],
                                    np.r_[new.descriptors, old.descriptors],
                                    np.r_[new.view, old.view])
                    step = np.r_[step, self.part_kp_step[i][keep]]
                self.part_keypoints[i] = new
                self.part_kp_step[i] = step
            n = cloud.normals[idx].sum(axis=0)
            if np.linalg.norm(n) > 1e-9:
                self.normals[i] = n / np.linalg.norm(n)
        return out

    def _landing_segment(self, seg: np.ndarray, i: int) -> int:
        """With `anchor_by_surface`, the current segment that most of part i's kept surface
        (as its fit carried it) lands on, within `inlier_threshold`; -1 (the nearest point
        decides) when less than `surface_check` of it lands anywhere, or when off."""
        cfg = self.config
        if not cfg.anchor_by_surface or cfg.segments is None or self._tree is None:
            return -1
        pts = self.part_surface[i][0]
        if len(pts) < 10:
            return -1
        d, j = self._tree.query(pts, distance_upper_bound=cfg.inlier_threshold)
        on = np.isfinite(d)
        if not on.any() or on.mean() < cfg.surface_check:
            return -1
        return int(np.bincount(seg[j[on]]).argmax())

    def _kp_members(self, kps: Keypoints, kp_seg: np.ndarray, centre: np.ndarray,
                    s: int) -> np.ndarray:
        if len(kps) == 0:
            return np.zeros(0, np.int64)
        inside = np.linalg.norm(kps.points - centre, axis=1) <= self.config.radius
        if self.config.segments is not None:
            inside &= kp_seg == s
        return np.flatnonzero(inside)

    def _birth(self, cloud: Cloud, seg: np.ndarray, kps: Keypoints, kp_seg: np.ndarray,
               members: dict[int, np.ndarray]) -> int:
        """New parts on the grid where cloud points are not covered by a part."""
        cfg = self.config
        if len(cloud) == 0:
            return 0
        covered = np.zeros(len(cloud), bool)
        for i in range(self.n_parts):
            idx = members.get(i)
            if idx is None:
                idx, _ = self._members(cloud, seg, self.centres[i])
            covered[idx] = True
        free = np.flatnonzero(~covered)
        if len(free) == 0:
            return 0
        g = cfg.grid or cfg.radius
        cell = np.floor(cloud.points[free] / g).astype(np.int64)
        key = np.c_[cell, seg[free]]
        _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        inv = inv.reshape(-1)
        new_centres = []
        for k in np.flatnonzero(counts >= cfg.min_part_points):
            pts = free[inv == k]
            mean = cloud.points[pts].mean(axis=0)
            c = cloud.points[pts[np.argmin(np.linalg.norm(cloud.points[pts] - mean, axis=1))]]
            # A part needs key points to be tracked at all; one without enough would only
            # ever be "not seen".
            s_c = int(seg[pts[0]])
            if (not cfg.surface_fit
                    and len(self._kp_members(kps, kp_seg, c, s_c)) < cfg.min_part_keypoints):
                continue
            new_centres.append(c)
        if not new_centres:
            return 0
        # Grid order (sorted by cell) is deterministic; keep it so ids are reproducible.
        C = np.asarray(new_centres)
        start = self.n_parts
        self.centres = np.r_[self.centres, C]
        self.positions = np.r_[self.positions, C]
        self.normals = np.r_[self.normals, np.zeros_like(C)]
        self.born = np.r_[self.born, np.full(len(C), self.n_steps, np.int64)]
        self.last_seen = np.r_[self.last_seen, np.full(len(C), self.n_steps, np.int64)]
        self.found = np.r_[self.found, np.ones(len(C), bool)]
        self.part_segment = np.r_[self.part_segment, np.full(len(C), -1, np.int64)]
        self.part_keypoints += [Keypoints.empty() for _ in range(len(C))]
        self.part_kp_step += [np.zeros(0, np.int64) for _ in range(len(C))]
        self.part_surface += [_NO_SURFACE for _ in range(len(C))]
        got = self._reanchor(cloud, seg, kps, kp_seg, np.arange(start, self.n_parts))
        members.update(got)
        return len(C)

    # ------------------------------------------------------------------ state

    def save(self) -> dict[str, Any]:
        """JSON-ready state (arrays as compressed base64 npz)."""
        buf = io.BytesIO()
        lens = np.array([len(k) for k in self.part_keypoints], np.int64)
        kp_pts = (np.concatenate([k.points for k in self.part_keypoints])
                  if self.part_keypoints else np.zeros((0, 3)))
        kp_desc = (np.concatenate([k.descriptors for k in self.part_keypoints])
                   if self.part_keypoints else np.zeros((0, 128), np.float32))
        kp_step = (np.concatenate(self.part_kp_step) if self.part_kp_step
                   else np.zeros(0, np.int64))
        prev = self._prev_kps or Keypoints.empty()
        s_lens = np.array([len(p) for p, _ in self.part_surface], np.int64)
        s_pts = (np.concatenate([p for p, _ in self.part_surface]) if self.part_surface
                 else np.zeros((0, 3)))
        s_rgb = (np.concatenate([c for _, c in self.part_surface]) if self.part_surface
                 else np.zeros((0, 3), np.uint8))
        np.savez_compressed(buf, surf_lens=s_lens, surf_pts=s_pts.astype(np.float32),
                            surf_rgb=s_rgb.astype(np.uint8), centres=self.centres, positions=self.positions,
                            normals=self.normals, born=self.born, last_seen=self.last_seen,
                            found=self.found,
                            part_segment=self.part_segment, lens=lens, kp_pts=kp_pts,
                            kp_desc=np.round(kp_desc).clip(0, 255).astype(np.uint8),
                            kp_step=kp_step, prev_pts=prev.points,
                            prev_desc=np.round(prev.descriptors).clip(0, 255).astype(np.uint8),
                            prev_view=prev.view, prev_seg=self._prev_kp_seg)
        return {"config": self.config.to_dict(), "n_steps": self.n_steps,
                "arrays": base64.b64encode(buf.getvalue()).decode("ascii")}

    @classmethod
    def load(cls, state: dict[str, Any]) -> PartTracker:
        """Inverse of `save`."""
        t = cls(TrackerConfig.from_dict(state["config"]))
        z = np.load(io.BytesIO(base64.b64decode(state["arrays"])))
        t.centres, t.positions, t.normals = z["centres"], z["positions"], z["normals"]
        t.born = z["born"]
        t.last_seen = z["last_seen"]
        t.part_segment = z["part_segment"]
        t.n_steps = int(state["n_steps"])
        # saved before `found` was kept: as it was read then
        t.found = z["found"].astype(bool) if "found" in z else t.last_seen == t.n_steps
        ends = np.cumsum(z["lens"])
        starts = ends - z["lens"]
        t.part_keypoints = [
            Keypoints(z["kp_pts"][a:b], z["kp_desc"][a:b].astype(np.float32),
                      np.zeros(b - a, np.int64)) for a, b in zip(starts, ends, strict=True)]
        # States saved before the growing model and segment fits lack these keys.
        step = z["kp_step"] if "kp_step" in z else np.full(int(ends[-1]) if len(ends) else 0,
                                                           t.n_steps, np.int64)
        t.part_kp_step = [step[a:b] for a, b in zip(starts, ends, strict=True)]
        if "surf_lens" in z:
            e = np.cumsum(z["surf_lens"])
            t.part_surface = [(z["surf_pts"][a:b].astype(np.float64), z["surf_rgb"][a:b])
                              for a, b in zip(e - z["surf_lens"], e, strict=True)]
        else:  # saved before the surfaces were kept
            t.part_surface = [_NO_SURFACE for _ in range(len(t.centres))]
        if "prev_pts" in z and len(z["prev_pts"]):
            t._prev_kps = Keypoints(z["prev_pts"], z["prev_desc"].astype(np.float32),
                                    z["prev_view"])
            t._prev_kp_seg = z["prev_seg"]
        return t
