"""The live 3-D view: a viser scene of the focused session.

What it shows (one session at a time, the focused one), in the robot frame (metres, z up):
- the table top as a box, the robot's base axes, and the arm drawn from its URDF
  (`robots.arm_model`) in the posture the episode's parts view reports (the last view of an
  observation, or the end of the push stroke after a push); camera frustums of the latest
  observation, small and thin;
- the part clouds as soon as the parts are known, in a neutral grey while there is no
  belief for the current step (a label says the sampler is thinking), then coloured by
  - one posterior sample, stepped with the GUI's buttons (previous, play/pause, next; while
    playing it advances every `cycle_s`),
  - the consensus,
  - per-part uncertainty (blue certain, red uncertain),
  - the pair probability of the selected part: every part coloured by P(same object as the
    selected one), the belief's coassignment row through `colour_map`;
- a small clickable sphere at every part's centre: viser's point clouds raise no click
  events, so the spheres are the picking handles; a click selects that part on the page,
  and a shift-drag rectangle selects every part whose centre it encloses (projected with the
  client's camera on the server);
- the top five candidate pushes as arrows from their planned start along the planned
  direction, length, thickness and colour growing with the expected gain, with a label
  giving the best one's gain;
- for recognition sessions, the set-up in the hand's world (the wrist pivot at the origin):
  the held object, the hand and the head camera; one view sphere per candidate object in a
  row above it, each with its particles sized by weight and labelled with P(object); and a
  sphere with the expected entropy after turning to each raster viewpoint (the episode's
  raster, else current entropy minus each candidate's gain), the proposal marked.
- a past step, when `focus(session, at=K, ...)` asks for one: the stored parts view and the
  belief of step K (the live clouds moved to step K's centres), the push made from it, and
  "step K of T (replay)", kept until `focus(session)` without `at`.

Threads, and how work moves between them (nothing is shared without a hand-off):
- uvicorn's event loop owns the sessions. It calls `Viewer._on_event` (a session listener)
  which takes a `Snapshot` of the session (cheap: references to arrays the session replaces,
  never mutates) and hands it to the drawing thread through `_latest` under `_lock` plus the
  `_dirty` event. A replayed step's snapshot is made from the arguments of `focus`.
- the drawing thread (`nudge-viewer`) is the only one that calls viser's scene and GUI API.
  It draws the latest snapshot as updates (moved points, changed colours, a few joint
  frames after a push; viser sends nothing for an unchanged value) and, between snapshots,
  steps the sample colouring while playing.
- viser runs its own event loop in its own thread and runs click, GUI and client-connect
  callbacks in its thread pool. A page's camera is aimed by the drawing thread and, when a
  page connects, by the connect callback, one at a time under `_camera_lock`. A click is
  passed back to uvicorn's loop with `loop.call_soon_threadsafe`, where the session
  publishes a "selection" event to the operator pages; GUI callbacks only set display flags
  and wake the drawing thread. The 3-D view never acts: moving the robot or labelling goes
  through REST with the operator token.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import tempfile
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

log = logging.getLogger("nudge.viewer")

Colouring = Literal["samples", "consensus", "uncertainty", "pair"]
COLOURINGS: tuple[str, ...] = ("samples", "consensus", "uncertainty", "pair")

#: 20 distinguishable colours (RGB, 0-255) for objects; index = label modulo 20
PALETTE = np.array(
    [
        [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
        [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207],
        [174, 199, 232], [255, 187, 120], [152, 223, 138], [255, 152, 150], [197, 176, 213],
        [196, 156, 148], [247, 182, 210], [199, 199, 199], [219, 219, 141], [158, 218, 229],
    ],
    dtype=np.uint8,
)
SELECTED = np.array([255, 255, 0], np.uint8)
#: parts without a belief for the current step
NEUTRAL = np.array([175, 175, 175], np.uint8)
#: the colour map of pair probabilities and the entropy raster (viridis, 0 -> 1)
_MAP_STOPS = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
_MAP_RGB = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], float)
#: candidate pushes drawn at once
TOP_ARROWS = 5
#: nice value of the drawing thread (it yields to the thread serving requests)
DRAW_NICE = 5
#: recognition layout (metres, the in-hand set-up's frame): view sphere radius, the row of
#: object spheres (height above the wrist, spacing) and the raster sphere's centre
SPHERE_RADIUS = 0.05
SPHERE_ROW_Z = 0.2
SPHERE_SPACING = 0.13
RASTER_CENTRE = (0.0, -0.2, 0.03)
#: the camera's up direction (the robot frame's z)
CAMERA_UP = (0.0, 0.0, 1.0)
#: where the view sphere of recognition sessions is drawn when there is a single object
VIEW_SPHERE_CENTRE = (0.0, 0.0, SPHERE_ROW_Z)


def colour_map(values: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours of values in [0, 1] (clipped; NaN as 0): viridis, dark blue-purple
    at 0, yellow at 1."""
    v = np.clip(np.nan_to_num(np.asarray(values, float), nan=0.0), 0.0, 1.0).reshape(-1)
    out = np.stack([np.interp(v, _MAP_STOPS, _MAP_RGB[:, c]) for c in range(3)], axis=1)
    return np.round(out).astype(np.uint8)


@dataclass(frozen=True, eq=False)
class Snapshot:
    """What the view needs of a session, taken on uvicorn's loop.

    clouds: per part (M_i, 3) float32 metres, robot frame (empty list if the episode gives
    none); centres: (N, 3) metres; samples: (S, N) posterior samples of the labels; consensus
    (N,); uncertainty (N,) in [0, 1]; coassignment (N, N) pair probabilities or None;
    has_belief: the belief is the current step's (else parts are drawn neutral); arrows: the
    candidate pushes best first, each (part, planned start (3,) m, direction (3,) unit, gain
    in nats); made: the push made from a replayed step, (part, start, direction) or None;
    cameras: (C, 4, 4) T_robot_camera; arm: (joint names, joints (J,) radians, T_robot_base
    (4, 4)) or None; table: (5,) [x_min, x_max, y_min, y_max, z] metres or None; status: the
    session's status ("thinking", "acting", ...); at: the replayed step or None (live);
    n_steps: the session's steps;
    particles: recognition only, (P, 3) unit viewpoints, (P,) object index, (P,) weights;
    recognition: `RecognitionSession.view_display()` (objects, probabilities, entropy,
    viewpoint, candidates, scene) or None."""

    session_id: str
    kind: str
    version: int
    clouds: list[np.ndarray]
    centres: np.ndarray
    samples: np.ndarray
    consensus: np.ndarray
    uncertainty: np.ndarray
    arrows: list[tuple[int, np.ndarray, np.ndarray, float]]
    cameras: np.ndarray | None = None
    particles: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    selected: int | None = None
    labels: dict[int, Any] = field(default_factory=dict)
    coassignment: np.ndarray | None = None
    has_belief: bool = False
    made: tuple[int, np.ndarray, np.ndarray] | None = None
    arm: tuple[tuple[str, ...], np.ndarray, np.ndarray] | None = None
    table: np.ndarray | None = None
    status: str = "idle"
    at: int | None = None
    n_steps: int = 0
    recognition: dict[str, Any] | None = None


def _unit(d: Any) -> np.ndarray:
    v = np.asarray(d, float).reshape(3)
    return v / max(float(np.linalg.norm(v)), 1e-9)


def snapshot_of(session: Any, selected: int | None = None, *, at: int | None = None,
                view: Any = None, belief: Any = None) -> Snapshot:
    """A Snapshot of a `server.sessions.Session` (call on the loop that owns the session).

    With `at` (a replayed step) the segmentation scene is `view` (a `PartsView` stored at step
    `at`, or None: the log's first-seen positions) and the colours are `belief`'s (a
    `core.segmentation.belief.Belief` of step `at`); a recognition replay shows the belief of
    iteration `at` from the session's record."""
    n = session.n_parts
    live = at is None
    view = getattr(session, "view", None) if live else view
    log_ = getattr(session, "log", None)
    n_steps = int(session.n_steps)
    centres = np.zeros((n, 3))
    if view is not None and getattr(view, "n_parts", 0):
        c = np.asarray(view.centres, float).reshape(-1, 3)
        n = len(c) if not live else n
        centres = np.zeros((n, 3))
        centres[: min(n, len(c))] = c[:n]
        if not live and log_ is not None and log_.positions is not None and len(c) < n:
            centres[len(c):] = np.asarray(log_.positions, float)[len(c):n]
    elif log_ is not None and log_.positions is not None:
        if not live:
            n = int(np.count_nonzero(np.asarray(log_.born) <= at))
        centres = np.asarray(log_.positions, float)[:n]
    live_clouds = [np.asarray(c, np.float32).reshape(-1, 3) for c in getattr(session, "clouds", ())]
    if live:
        clouds = live_clouds[:n]
    else:
        clouds = _moved_clouds(live_clouds, getattr(getattr(session, "view", None), "centres", None),
                               centres)
    b = getattr(session, "belief", None) if live else belief
    has = (b is not None and len(b.consensus) >= n and n > 0
           and (not live or (int(b.t) == n_steps and len(b.consensus) == n)))
    if has:
        samples = np.asarray(b.samples)[:, :n]
        consensus = np.asarray(b.consensus)[:n]
        unc = np.nan_to_num(np.asarray(b.uncertainty, float)[:n], nan=1.0)
        co = np.asarray(b.coassignment, float)[:n, :n]
    else:
        samples, consensus, unc, co = np.zeros((0, n), np.int64), np.arange(n), np.ones(n), None
    arrows: list[tuple[int, np.ndarray, np.ndarray, float]] = []
    made = None
    prop = session.proposal
    if session.kind == "segmentation" and live and prop is not None and prop.status == "open":
        for cand in prop.ranked[prop.index : prop.index + TOP_ARROWS]:
            part, plan = cand.get("part"), cand.get("plan")
            if part is None or plan is None or not 0 <= part < n:
                continue
            arrows.append((int(part), np.asarray(plan["start"], float), _unit(plan["direction"]),
                           float(cand["gain"])))
    elif session.kind == "segmentation" and not live:
        plans = getattr(view, "plans", ()) if view is not None else ()
        for part, gain in (list(getattr(b, "gains", ()) or ()) if b is not None else [])[:TOP_ARROWS]:
            if 0 <= part < len(plans) and plans[part] is not None:
                arrows.append((int(part), np.asarray(plans[part].start, float),
                               _unit(plans[part].direction), float(gain)))
        steps = getattr(session, "steps", [])
        if 0 <= at < len(steps) and steps[at].get("plan") and steps[at].get("action") is not None:
            p = steps[at]["plan"]
            made = (int(steps[at]["action"]), np.asarray(p["start"], float), _unit(p["direction"]))
    cams = None
    if view is not None and len(getattr(view, "cameras", ())):
        cams = np.asarray(view.cameras, float).reshape(-1, 4, 4)
    arm = None
    if view is not None and len(getattr(view, "joints", ())) and view.joint_names:
        arm = (tuple(view.joint_names), np.asarray(view.joints, float),
               np.asarray(view.T_robot_base, float))
    table = None
    if view is not None and len(getattr(view, "table", ())) == 5:
        table = np.asarray(view.table, float)
    particles = getattr(session, "view_particles", None)
    display = getattr(session, "view_display", None)
    rec = display() if callable(display) else None
    if rec is not None and not live:
        its = session.iterations()
        if 0 <= at < len(its):
            rec = {**rec, "probabilities": its[at].get("probabilities"),
                   "entropy": its[at].get("entropy"), "viewpoint": its[at].get("viewpoint")}
    return Snapshot(
        session_id=session.id,
        kind=session.kind,
        version=session.version,
        clouds=clouds,
        centres=centres,
        samples=np.asarray(samples),
        consensus=np.asarray(consensus),
        uncertainty=np.asarray(unc, float),
        arrows=arrows,
        cameras=cams,
        particles=particles() if callable(particles) else None,
        selected=selected if selected is None or 0 <= selected < n else None,
        labels=dict(session.labels),
        coassignment=co,
        has_belief=bool(has),
        made=made,
        arm=arm,
        table=table,
        status=str(getattr(session, "status", "idle")),
        at=None if live else int(at),
        n_steps=n_steps,
        recognition=rec,
    )


def _moved_clouds(clouds: list[np.ndarray], now: Any, then: np.ndarray) -> list[np.ndarray]:
    """The live part clouds translated from their centres now to the centres of a replayed
    step (display only: a part's turn since then is not undone); parts without a live
    cloud get none."""
    if now is None or not clouds:
        return []
    now = np.asarray(now, float).reshape(-1, 3)
    out = []
    for i in range(len(then)):
        if i < len(clouds) and i < len(now):
            out.append((clouds[i] + (then[i] - now[i]).astype(np.float32)).astype(np.float32))
        else:
            out.append(np.zeros((0, 3), np.float32))
    return out


def parts_in_rect(
    centres: np.ndarray,
    position: np.ndarray,
    wxyz: np.ndarray,
    fov: float,
    aspect: float,
    screen_min: tuple[float, float],
    screen_max: tuple[float, float],
) -> list[int]:
    """Parts whose centre a camera sees inside a screen rectangle.

    centres (N, 3) metres, robot frame; the camera as viser reports it: `position` (3,) and
    `wxyz` (R in P_world = R p_camera + position), OpenCV axes (x right, y down, z forward),
    vertical `fov` in radians, `aspect` = width / height; the rectangle in normalised image
    coordinates (0..1, origin top left)."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = (float(v) for v in wxyz)
    R = Rotation.from_quat([x, y, z, w]).as_matrix()
    p = (np.asarray(centres, float) - np.asarray(position, float)) @ R  # rows: R^T (c - t)
    t = np.tan(fov / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = 0.5 + 0.5 * (p[:, 0] / p[:, 2]) / (aspect * t)
        v = 0.5 + 0.5 * (p[:, 1] / p[:, 2]) / t
    inside = (
        (p[:, 2] > 0)
        & (u >= screen_min[0]) & (u <= screen_max[0])
        & (v >= screen_min[1]) & (v <= screen_max[1])
    )
    return [int(i) for i in np.flatnonzero(inside)]


def part_colours(snap: Snapshot, colouring: Colouring, sample: int) -> np.ndarray:
    """(N, 3) uint8 colour of every part for this colouring (and sample index); neutral grey
    without a belief for the step shown, and for "pair" without a selected part."""
    n = len(snap.centres)
    sel = snap.selected if snap.selected is not None and 0 <= snap.selected < n else None
    if not snap.has_belief:
        out = np.tile(NEUTRAL, (n, 1))
    elif colouring == "uncertainty":
        u = np.clip(snap.uncertainty, 0.0, 1.0)[:, None]
        cold, hot = np.array([40, 90, 220.0]), np.array([230, 40, 30.0])
        out = ((1 - u) * cold + u * hot).astype(np.uint8)
    elif colouring == "pair":
        if sel is None or snap.coassignment is None:
            out = np.tile(NEUTRAL, (n, 1))
        else:
            out = colour_map(snap.coassignment[sel, :n])
    else:
        labels = snap.consensus if colouring == "consensus" or len(snap.samples) == 0 else (
            snap.samples[sample % len(snap.samples)]
        )
        out = PALETTE[np.asarray(labels, np.int64)[:n] % len(PALETTE)]
    if sel is not None:
        out = out.copy()
        out[sel] = SELECTED
    return out


def arrow_geometry(arrows: list[tuple[int, np.ndarray, np.ndarray, float]]
                   ) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """Per candidate push: (segment (2, 3) from the planned start, metres; colour (3,) uint8;
    shaft radius, metres). Length (4..12 cm), thickness and colour (pale to deep orange)
    grow with the gain relative to the best candidate's."""
    if not arrows:
        return []
    gains = np.array([max(0.0, g) for *_, g in arrows], float)
    top = max(float(gains.max()), 1e-12)
    out = []
    pale, deep = np.array([250.0, 215, 150]), np.array([215.0, 45, 0])
    for (_part, start, d, _g), g in zip(arrows, gains, strict=True):
        r = g / top
        length = 0.04 + 0.08 * r
        colour = np.round((1 - r) * pale + r * deep).astype(np.uint8)
        out.append((np.stack([start, start + length * d]), colour, 0.002 + 0.003 * r))
    return out


def entropy_raster(rec: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """The expected entropy after the next turn: ((C, 2) viewpoints [elevation (polar),
    azimuth] degrees, hand frame; (C,) nats). The episode's own raster when it sent one,
    else the candidates' current entropy minus gain (the planner's expected information
    gain); empty when neither is known."""
    scene = rec.get("scene") or {}
    raster = scene.get("raster") or {}
    vps = np.asarray(raster.get("viewpoints") or [], float).reshape(-1, 2)
    h = np.asarray(raster.get("expected_entropy") or [], float).reshape(-1)
    if len(vps) and len(vps) == len(h):
        return vps, h
    cands = rec.get("candidates") or []
    entropy = rec.get("entropy")
    if not cands or entropy is None:
        return np.zeros((0, 2)), np.zeros(0)
    vps = np.array([c["viewpoint"] for c in cands], float).reshape(-1, 2)
    return vps, float(entropy) - np.array([c["gain"] for c in cands], float)


def status_text(snap: Snapshot) -> str:
    """The line the view shows above the scene ("" for none)."""
    lines = []
    if snap.at is not None:
        lines.append(f"step {snap.at} of {snap.n_steps} (replay)")
    if snap.kind == "segmentation" and len(snap.centres):
        if snap.at is None and (snap.status == "thinking" or not snap.has_belief):
            lines.append("sampler thinking...")
    if snap.status == "acting" and snap.at is None:
        lines.append("robot acting...")
    return "\n".join(lines)


def _wxyz(R: np.ndarray) -> tuple[float, float, float, float]:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, float)[:3, :3]).as_quat()
    return float(w), float(x), float(y), float(z)


def _xyz(p: Any) -> tuple[float, float, float]:
    a = np.asarray(p, float).reshape(-1)
    return float(a[0]), float(a[1]), float(a[2])


class Viewer:
    """The viser scene publisher (see the module docstring for the threads)."""

    def __init__(self, host: str, port: int, manager: Any, *, cycle_s: float = 0.8) -> None:
        self.host = host
        self.requested_port = port
        self.manager = manager
        self.cycle_s = cycle_s
        self.colouring: Colouring = "samples"
        self.playing = True  # the sample colouring advances on its own
        self.focused: str | None = None
        self.selected: dict[str, int | None] = {}
        self.server: Any = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._lock = threading.Lock()
        self._latest: Snapshot | None = None
        self._dirty = threading.Event()
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        #: replayed steps by session: (step, view, belief) given to `focus`
        self._replay: dict[str, tuple[int, Any, Any]] = {}
        self._drawn: Snapshot | None = None
        self._cloud: Any = None
        self._offsets: np.ndarray = np.zeros(1, np.int64)
        self._handles: list[Any] = []
        self._particle_clouds: list[Any] = []
        self._nodes: dict[str, Any] = {}  # the focused session's other scene nodes, by name
        self._keys: dict[str, Any] = {}  # what each layer drew last (redraw only on change)
        self._arm: Any = None  # ViserUrdf, made on first use and kept across sessions
        self._arm_failed = False
        self._arm_dir: tempfile.TemporaryDirectory[str] | None = None
        self._gui: dict[str, Any] = {}
        self._framed: str | None = None  # the session the camera was last aimed at
        #: (eye, target) of that aim, robot frame, metres; written under `_camera_lock`
        self._framing: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
        self._camera_lock = threading.Lock()
        self._sample = 0
        self.updates = 0  # scene updates sent (for the benchmark)

    @property
    def port(self) -> int:
        return self.server.get_port() if self.server is not None else self.requested_port

    # ----------------------------------------------------------- uvicorn's loop side

    def start(self) -> None:
        """Start viser (its own thread) and the drawing thread; call on uvicorn's loop."""
        import viser

        self.loop = asyncio.get_running_loop()
        self.server = viser.ViserServer(host=self.host, port=self.requested_port, verbose=False)
        self.server.scene.set_up_direction("+z")
        # the table top, seen from the operator's side of the robot
        self._set_initial_camera((1.25, -0.85, 0.75), (0.5, 0.0, 0.05))
        self.server.on_client_connect(self._aim_new_client)
        self.server.scene.add_frame("/robot", axes_length=0.06, axes_radius=0.003)
        self._add_gui()

        @self.server.scene.on_rect_select(modifier="shift")
        def _(event: Any) -> None:  # viser's thread pool: shift-drag selects many parts
            snap = self._drawn  # one reference read; the drawing thread replaces, never edits
            if snap is None or self.loop is None:
                return
            cam = event.client.camera
            parts = parts_in_rect(
                snap.centres, cam.position, cam.wxyz, cam.fov, cam.aspect,
                event.screen_min, event.screen_max,
            )
            self.loop.call_soon_threadsafe(self._select_many_on_loop, snap.session_id, parts)

        self.manager.listeners.append(self._on_event)
        self._thread = threading.Thread(target=self._draw_loop, name="nudge-viewer", daemon=True)
        self._thread.start()

    def _add_gui(self) -> None:
        """The colouring controls (created on uvicorn's loop before the drawing thread runs;
        their callbacks, in viser's thread pool, only set display flags)."""
        gui = self.server.gui
        dropdown = gui.add_dropdown("colouring", COLOURINGS, initial_value=self.colouring)
        steps = gui.add_button_group("sample", ("previous", "play/pause", "next"))
        text = gui.add_markdown("")

        @dropdown.on_update
        def _(_: Any) -> None:
            if dropdown.value != self.colouring:
                self.set_colouring(dropdown.value)  # type: ignore[arg-type]

        @steps.on_click
        def _(event: Any) -> None:
            choice = event.target.value
            if choice == "play/pause":
                self.set_playing(not self.playing)
            else:
                self.step_sample(-1 if choice == "previous" else 1)

        self._gui = {"colouring": dropdown, "sample": steps, "text": text}

    def stop(self) -> None:
        self._closing.set()
        self._dirty.set()
        if self._thread is not None:
            self._thread.join(5)
        if self.server is not None:
            self.server.stop()
        if self._arm_dir is not None:
            self._arm_dir.cleanup()

    def focus(self, session: Any, *, at: int | None = None, view: Any = None,
              belief: Any = None) -> None:
        """Show this session (on uvicorn's loop). With `at`, show step `at` as stored: `view`
        (the `PartsView` stored then, or None) and `belief` (a
        `core.segmentation.belief.Belief` of that step), and keep showing it, whatever the
        session does meanwhile, until `focus(session)` without `at`."""
        self.focused = session.id
        if at is None:
            self._replay.pop(session.id, None)
        else:
            self._replay[session.id] = (int(at), view, belief)
        self._take(session)

    def set_colouring(self, colouring: Colouring) -> None:
        """Thread-safe: the drawing thread picks it up at its next frame."""
        if colouring not in COLOURINGS:
            raise ValueError(f"unknown colouring {colouring!r} (one of {', '.join(COLOURINGS)})")
        self.colouring = colouring
        self._dirty.set()

    def step_sample(self, delta: int) -> None:
        """Thread-safe: show the next (delta 1) or previous (-1) posterior sample; stops
        playing."""
        self.playing = False
        self._sample += int(delta)
        self._dirty.set()

    def set_playing(self, playing: bool) -> None:
        """Thread-safe: the sample colouring advances every `cycle_s` while playing."""
        self.playing = bool(playing)
        self._dirty.set()

    def _on_event(self, session: Any, event: dict[str, Any]) -> None:
        if event.get("type") == "deleted":
            self._replay.pop(session.id, None)
            if self.focused == session.id:
                self.focused = None
                with self._lock:
                    self._latest = None
                self._dirty.set()
            return
        if self.focused is None:
            self.focused = session.id  # the first session that does something is shown
        if session.id != self.focused or session.id in self._replay:
            return  # a replayed step stays on screen until the page asks for live again
        # "session" events carry the status (thinking, acting) and the first parts after a
        # start: a snapshot is references only, and the drawing thread sends what changed
        if event.get("type") in ("step", "belief", "proposal", "labels", "session"):
            self._take(session)

    def _take(self, session: Any) -> None:
        at, view, belief = self._replay.get(session.id, (None, None, None))
        snap = snapshot_of(session, self.selected.get(session.id), at=at, view=view, belief=belief)
        with self._lock:
            self._latest = snap
        self._dirty.set()

    def _select_on_loop(self, session_id: str, part: int) -> None:
        """Runs on uvicorn's loop (scheduled from viser's thread)."""
        session = self.manager.sessions.get(session_id)
        if session is None:
            return
        self.selected[session_id] = part
        session.publish({"type": "selection", "part": part})
        self._take(session)

    def _select_many_on_loop(self, session_id: str, parts: list[int]) -> None:
        """Runs on uvicorn's loop (scheduled from viser's thread): a rectangle selection."""
        session = self.manager.sessions.get(session_id)
        if session is None:
            return
        self.selected[session_id] = parts[0] if parts else None
        session.publish({"type": "selection", "part": parts[0] if parts else None, "parts": parts})
        self._take(session)

    # -------------------------------------------------------------- drawing thread

    def _draw_loop(self) -> None:
        # On Linux a thread has its own nice value: drawing yields the CPU to uvicorn's loop.
        with contextlib.suppress(OSError, AttributeError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), DRAW_NICE)
        next_cycle = time.monotonic() + self.cycle_s
        while not self._closing.is_set():
            woke = self._dirty.wait(max(0.0, next_cycle - time.monotonic()))
            if self._closing.is_set():
                break
            try:
                if woke:
                    self._dirty.clear()
                    with self._lock:
                        snap = self._latest
                    self._draw(snap)
                if time.monotonic() >= next_cycle:
                    next_cycle = time.monotonic() + self.cycle_s
                    drawn = self._drawn
                    if (self.playing and self.colouring == "samples" and drawn is not None
                            and drawn.has_belief and len(drawn.samples) > 1):
                        self._sample += 1
                        self._recolour(drawn)
                        self._draw_text(drawn)
            except Exception:  # a drawing error must not end the view
                log.exception("drawing the 3-D view")

    def _clear_session(self) -> None:
        """Remove the drawing of the session shown (the arm and the base stay)."""
        for h in [*self._handles, *self._particle_clouds, *self._nodes.values()]:
            with contextlib.suppress(Exception):
                h.remove()
        if self._cloud is not None:
            with contextlib.suppress(Exception):
                self._cloud.remove()
        self._cloud, self._handles, self._particle_clouds, self._nodes = None, [], [], {}
        self._offsets = np.zeros(1, np.int64)
        self._keys = {}
        self._drawn = None
        if self._arm is not None:
            self._arm_root.visible = False

    def _node(self, name: str, make: Any) -> Any:
        """Add (or replace) the session node `name`: `make(name)` calls viser's add_*."""
        h = make(name)
        self._nodes[name] = h
        return h

    def _drop(self, *names: str) -> None:
        for name in names:
            h = self._nodes.pop(name, None)
            if h is not None:
                with contextlib.suppress(Exception):
                    h.remove()

    def _changed(self, layer: str, key: Any) -> bool:
        """True (and remembered) when the layer's key differs from what it drew last."""
        old = self._keys.get(layer, None)
        same = old is not None and type(old) is type(key) and _same(old, key)
        if same:
            return False
        self._keys[layer] = key
        return True

    def _draw(self, snap: Snapshot | None) -> None:
        old = self._drawn
        if snap is None:
            if old is not None:
                self._clear_session()
            self._draw_status("")
            return
        if old is not None and old.session_id != snap.session_id:
            # another session's drawing (frustums, arrows, particles) must not stay on screen
            self._clear_session()
            old = None
        if snap.kind == "segmentation":
            self._draw_parts(snap, old)
            self._drawn = snap
            self._recolour(snap)
            self._draw_arrows(snap)
            self._draw_cameras(snap)
            self._draw_arm(snap)
            self._draw_table(snap)
        else:
            self._drawn = snap
            self._draw_recognition(snap)
        self._frame_scene(snap)
        self._draw_status(status_text(snap), snap)
        self._draw_text(snap)

    # ---- segmentation layers

    def _draw_parts(self, snap: Snapshot, old: Snapshot | None) -> None:
        same_geometry = (
            old is not None
            and len(old.clouds) == len(snap.clouds)
            and all(a is b for a, b in zip(old.clouds, snap.clouds, strict=True))
            and old.centres.shape == snap.centres.shape
            and np.array_equal(old.centres, snap.centres)
            and len(self._handles) == len(snap.centres)
        )
        if same_geometry:
            return
        if old is not None and len(old.centres) == len(snap.centres) == len(self._handles):
            self._move_geometry(snap)  # after a push: move what moved, rebuild nothing
        else:
            self._draw_geometry(snap)

    def _frame_scene(self, snap: Snapshot) -> None:
        """Aim the camera at the scene: for pages opened from now on, and, when the view
        switches to another session (or its first parts appear), for the pages open now (not
        on every redraw: an operator who turned the view keeps it)."""
        if snap.kind == "segmentation":
            if len(snap.centres) == 0:
                return
            lo, hi = snap.centres.min(axis=0), snap.centres.max(axis=0)
            target = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
            span = max(float(np.max(hi[:2] - lo[:2])), 0.3)
            eye = target + span * np.array([0.75, -1.1, 0.8])
        else:
            if snap.recognition is None:
                return
            k = max(1, len(snap.recognition.get("objects") or []))
            width = max(0.4, (k + 1) * SPHERE_SPACING)
            target = np.array([0.0, 0.0, SPHERE_ROW_Z / 2])
            eye = target + width * np.array([0.7, -0.2, 0.3])
        framing = (_xyz(eye), _xyz(target))
        with self._camera_lock:
            if framing != self._framing:
                self._framing = framing
                self._set_initial_camera(*framing)
            if self._framed != snap.session_id:
                self._framed = snap.session_id
                for client in self.server.get_clients().values():
                    _aim(client, *framing)

    def _set_initial_camera(self, eye: tuple[float, float, float],
                            target: tuple[float, float, float]) -> None:
        """The camera of pages opened from now on and of their "Reset View" (robot frame,
        metres).

        A viser page applies its initial camera once, when the first of these three messages
        reaches it, taking viser's defaults for the ones still to come; and a new page gets
        the scene as a replay in windows, which it may draw one at a time. So the three go out
        together in one atomic block (one window, unless a window's size limit falls between
        them), position first: a page that took the position alone is at the right distance,
        whereas one that took the up direction alone (set once at start, it stayed early in
        the replay while each new aim moved the other two to its end) was left at viser's
        default position (3, 3, 3), 5 m from what it looks at."""
        camera = self.server.initial_camera
        with self.server.atomic():
            camera.position = eye
            camera.look_at = target
            camera.up = CAMERA_UP

    def _aim_new_client(self, client: Any) -> None:
        """viser's thread pool, at a page's first camera report: aim it at the scene shown.

        The drawing thread aims only the pages viser lists, and viser lists a page from its
        first camera report on: a page that connected just before the view switched session
        would keep the old session's initial camera."""
        with self._camera_lock:
            if self._framing is not None:
                _aim(client, *self._framing)

    def _move_geometry(self, snap: Snapshot) -> None:
        """Same parts, new poses: update the cloud's points and the handles' positions (a
        few messages instead of removing and re-adding every node)."""
        for h, c in zip(self._handles, snap.centres, strict=True):
            h.position = _xyz(c)  # viser sends nothing for an unchanged position
        sizes = np.array([len(c) for c in snap.clouds], np.int64)
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        if not snap.clouds or not sizes.sum():
            if self._cloud is not None:
                self._cloud.remove()
                self._cloud = None
            self._offsets = np.zeros(1, np.int64)
            return
        points = np.concatenate(snap.clouds, axis=0)
        if self._cloud is not None and np.array_equal(offsets, self._offsets):
            self._cloud.points = points
        else:
            self._offsets = offsets
            self._cloud = self.server.scene.add_point_cloud(
                "/parts/cloud", points=points, colors=np.zeros((len(points), 3), np.uint8),
                point_size=0.006, point_shape="circle",
            )

    def _draw_geometry(self, snap: Snapshot) -> None:
        scene = self.server.scene
        for h in self._handles:
            h.remove()
        self._handles = []
        sizes = np.array([len(c) for c in snap.clouds], np.int64)
        if snap.clouds and sizes.sum():
            self._offsets = np.concatenate([[0], np.cumsum(sizes)])
            points = np.concatenate(snap.clouds, axis=0)
            colours = np.zeros((len(points), 3), np.uint8)
            self._cloud = scene.add_point_cloud(
                "/parts/cloud", points=points, colors=colours, point_size=0.006, point_shape="circle"
            )
        else:
            self._offsets = np.zeros(1, np.int64)
            if self._cloud is not None:
                self._cloud.remove()
                self._cloud = None
        sid = snap.session_id
        for i, c in enumerate(snap.centres):
            h = scene.add_icosphere(
                f"/parts/handle_{i}", radius=0.012, color=(230, 230, 230), position=_xyz(c)
            )

            def clicked(_: Any, part: int = i) -> None:  # viser's thread pool
                assert self.loop is not None
                self.loop.call_soon_threadsafe(self._select_on_loop, sid, part)

            h.on_click(clicked)
            self._handles.append(h)

    def _recolour(self, snap: Snapshot) -> None:
        colours = part_colours(snap, self.colouring, self._sample)
        for i, h in enumerate(self._handles):
            if i < len(colours):
                h.color = tuple(int(x) for x in colours[i])  # unchanged colours send nothing
        if self._cloud is not None and len(self._offsets) > 1:
            per_point = np.repeat(colours[: len(self._offsets) - 1], np.diff(self._offsets), axis=0)
            self._cloud.colors = per_point
        self.updates += 1

    def _draw_arrows(self, snap: Snapshot) -> None:
        key = ([(p, s.tobytes(), d.tobytes(), g) for p, s, d, g in snap.arrows],
               None if snap.made is None else (snap.made[0], snap.made[1].tobytes(), snap.made[2].tobytes()))
        if not self._changed("arrows", key):
            return
        scene = self.server.scene
        self._drop(*[n for n in self._nodes if n.startswith("/proposal/")])
        for k, (seg, colour, radius) in enumerate(arrow_geometry(snap.arrows)):
            self._node(f"/proposal/arrow_{k}", lambda name, seg=seg, colour=colour, radius=radius:
                       scene.add_arrows(name, points=seg[None].astype(np.float32), colors=colour,
                                        shaft_radius=radius, head_radius=2.4 * radius,
                                        head_length=0.015))
        if snap.arrows:
            part, start, d, gain = snap.arrows[0]
            more = f" (top {len(snap.arrows)} shown)" if len(snap.arrows) > 1 else ""
            self._node("/proposal/gain", lambda name: scene.add_label(
                name, f"push {part}: {gain:.3f} nats{more}", position=_xyz(start - 0.02 * d),
                font_screen_scale=0.8))
        if snap.made is not None:
            part, start, d = snap.made
            self._node("/proposal/made", lambda name: scene.add_arrows(
                name, points=np.stack([start, start + 0.1 * d])[None].astype(np.float32),
                colors=(30, 110, 220), shaft_radius=0.003, head_radius=0.007, head_length=0.015))
            self._node("/proposal/made_label", lambda name: scene.add_label(
                name, f"pushed {part} from here", position=_xyz(start + 0.1 * d),
                font_screen_scale=0.8))

    def _draw_cameras(self, snap: Snapshot) -> None:
        cams = np.zeros((0, 4, 4)) if snap.cameras is None else snap.cameras
        if not self._changed("cameras", cams.tobytes()):
            return
        self._drop(*[n for n in self._nodes if n.startswith("/cameras/")])
        for k, T in enumerate(cams):
            self._node(f"/cameras/{k}", lambda name, T=T: self.server.scene.add_camera_frustum(
                name, fov=0.8, aspect=4 / 3, scale=0.03, thickness=0.0012, color=(150, 175, 215),
                wxyz=_wxyz(T), position=_xyz(T[:3, 3]), cast_shadow=False, receive_shadow=False))

    def _draw_table(self, snap: Snapshot) -> None:
        table = snap.table
        if table is None:
            from robots.config import RobotConfig

            cfg = RobotConfig()
            table = np.array([*cfg.table_x, *cfg.table_y, cfg.table_height])
        if not self._changed("table", np.asarray(table, float).tobytes()):
            return
        x0, x1, y0, y1, z = (float(v) for v in table)
        thick = 0.02
        self._node("/table", lambda name: self.server.scene.add_box(
            name, color=(222, 214, 200), dimensions=(x1 - x0, y1 - y0, thick),
            position=((x0 + x1) / 2, (y0 + y1) / 2, z - thick / 2 - 0.002),
            cast_shadow=False, receive_shadow=False))

    def _load_arm(self) -> bool:
        """Load the arm's URDF into the scene once (meshes sent to every client once)."""
        if self._arm is not None:
            return True
        if self._arm_failed:
            return False
        try:
            from pathlib import Path

            from viser.extras import ViserUrdf

            from robots.arm_model import iiwa_rod_urdf
            from robots.config import RobotConfig

            cfg = RobotConfig()
            self._arm_dir = tempfile.TemporaryDirectory(prefix="nudge-view-")
            path = iiwa_rod_urdf(Path(self._arm_dir.name), cfg.rod_length, cfg.rod_radius)
            self._arm_root = self.server.scene.add_frame("/arm", show_axes=False)
            self._arm = ViserUrdf(self.server, path, root_node_name="/arm",
                                  mesh_color_override=(190, 196, 206))
            self._arm_names = self._arm.get_actuated_joint_names()
        except Exception:  # e.g. yourdfpy missing: the view works without the arm
            log.exception("the arm's URDF could not be loaded; the 3-D view shows no arm")
            self._arm_failed = True
            return False
        return True

    def _draw_arm(self, snap: Snapshot) -> None:
        if snap.arm is None:
            if self._arm is not None:
                self._arm_root.visible = False
            return
        names, joints, T_robot_base = snap.arm
        key = (tuple(names), np.asarray(joints, float).tobytes(), np.asarray(T_robot_base).tobytes())
        if not self._changed("arm", key) or not self._load_arm():
            return
        q = dict(zip(names, (float(x) for x in joints), strict=True))
        if not set(self._arm_names) <= set(q):
            self._arm_root.visible = False  # another arm than the model: not drawn
            return
        self._arm_root.position = _xyz(T_robot_base[:3, 3])
        self._arm_root.wxyz = _wxyz(T_robot_base)
        # only the joint frames that moved are sent (viser skips unchanged poses)
        self._arm.update_cfg(np.array([q[n] for n in self._arm_names]))
        self._arm_root.visible = True

    def arm_joints(self) -> dict[str, float] | None:
        """The joints of the arm as drawn (radians, by name), or None when none is drawn."""
        if self._arm is None or not self._arm_root.visible:
            return None
        cfg = self._arm._urdf.cfg
        return {n: float(v) for n, v in zip(self._arm_names, cfg, strict=True)}

    # ---- labels and text

    def _draw_status(self, text: str, snap: Snapshot | None = None) -> None:
        if not self._changed("status", text):
            return
        if not text:
            self._drop("/status")
            return
        pos = (0.5, 0.0, 0.3)
        if snap is not None and snap.kind == "segmentation" and len(snap.centres):
            c = snap.centres
            pos = ((c[:, 0].min() + c[:, 0].max()) / 2, (c[:, 1].min() + c[:, 1].max()) / 2,
                   float(c[:, 2].max()) + 0.18)
        elif snap is not None:
            pos = (0.0, 0.0, SPHERE_ROW_Z + SPHERE_RADIUS + 0.08)
        self._node("/status", lambda name: self.server.scene.add_label(
            name, text, position=_xyz(pos), font_screen_scale=1.1, anchor="bottom-center"))

    def _draw_text(self, snap: Snapshot) -> None:
        """The GUI's line under the colouring controls."""
        text = self._gui.get("text")
        if text is None:
            return
        dropdown = self._gui["colouring"]
        if dropdown.value != self.colouring:
            dropdown.value = self.colouring
        if snap.kind != "segmentation":
            line = "recognition: view spheres per object; raster = expected entropy (nats)"
        elif not snap.has_belief:
            line = "no belief for this step yet: parts in grey"
        elif self.colouring == "samples" and len(snap.samples):
            line = (f"posterior sample {self._sample % len(snap.samples) + 1} of "
                    f"{len(snap.samples)}" + (" (playing)" if self.playing else ""))
        elif self.colouring == "pair":
            line = ("pair probability with the selected part (yellow): dark 0, yellow 1"
                    if snap.selected is not None else "pair probability: select a part")
        elif self.colouring == "uncertainty":
            line = "uncertainty: blue certain, red uncertain"
        else:
            line = "consensus: one colour per object"
        if snap.at is not None:
            line = f"step {snap.at} of {snap.n_steps} (replay). " + line
        text.content = line

    # ---- recognition

    def _draw_recognition(self, snap: Snapshot) -> None:
        rec = snap.recognition or {}
        objects = list(rec.get("objects") or [])
        k = max(1, len(objects))
        centres = np.array([[0.0, (i - (k - 1) / 2) * SPHERE_SPACING, SPHERE_ROW_Z] for i in range(k)])
        self._draw_spheres(centres, objects, rec)
        self._draw_particles(snap, centres)
        self._draw_raster(rec)
        self._draw_in_hand(rec.get("scene"))

    def _draw_spheres(self, centres: np.ndarray, objects: list[str], rec: dict[str, Any]) -> None:
        probs = rec.get("probabilities") or []
        labels = [f"{name}\nP = {float(probs[i]):.2f}" if i < len(probs) and probs[i] is not None
                  else name for i, name in enumerate(objects)]
        if self._changed("spheres", (centres.tobytes(), tuple(labels))):
            scene = self.server.scene
            for h in self._particle_clouds:
                with contextlib.suppress(Exception):
                    h.remove()
            self._particle_clouds = []
            self._keys.pop("particles", None)
            for i, c in enumerate(centres):
                self._particle_clouds.append(scene.add_icosphere(
                    f"/recognition/sphere_{i}", radius=SPHERE_RADIUS, color=(150, 150, 150),
                    wireframe=True, opacity=0.25, position=_xyz(c)))
            self._drop(*[n for n in self._nodes if n.startswith("/recognition/sphere_label")])
            for i, text in enumerate(labels):
                self._node(f"/recognition/sphere_label_{i}", lambda name, i=i, text=text:
                           scene.add_label(name, text, position=_xyz(centres[i] - (0, 0, SPHERE_RADIUS + 0.01)),
                                           anchor="top-center", font_screen_scale=0.8))

    def _draw_particles(self, snap: Snapshot, centres: np.ndarray) -> None:
        if snap.particles is None:
            return
        dirs, objs, w = snap.particles
        if not self._changed("particles", (np.asarray(dirs).tobytes(), np.asarray(w).tobytes())):
            return
        objs = np.asarray(objs, np.int64)
        w = np.asarray(w, float)
        at = centres[np.clip(objs, 0, len(centres) - 1)] + SPHERE_RADIUS * np.asarray(dirs, float)
        size = 0.002 + 0.007 * np.sqrt(w / max(float(np.max(w)), 1e-12))
        # viser point clouds have one size: bin particles by weight into a few clouds
        bins = np.digitize(size, np.quantile(size, [0.25, 0.5, 0.75]))
        spheres = [h for h in self._particle_clouds if not hasattr(h, "points")]
        for h in self._particle_clouds:
            if hasattr(h, "points"):
                h.remove()
        self._particle_clouds = spheres
        for b in range(4):
            sel = bins == b
            self._particle_clouds.append(self.server.scene.add_point_cloud(
                f"/recognition/particles_{b}", points=at[sel].astype(np.float32),
                colors=PALETTE[objs[sel] % len(PALETTE)],
                point_size=float(size[sel].mean()) if sel.any() else 0.004, point_shape="circle"))

    def _draw_raster(self, rec: dict[str, Any]) -> None:
        from core.recognition.view_sphere import to_unit

        vps, h = entropy_raster(rec)
        cands = rec.get("candidates") or []
        current = rec.get("viewpoint")
        key = (vps.tobytes(), h.tobytes(), None if not cands else tuple(cands[0]["viewpoint"]),
               None if current is None else tuple(current))
        if not self._changed("raster", key):
            return
        scene = self.server.scene
        self._drop(*[n for n in self._nodes if n.startswith("/recognition/raster")])
        if not len(vps):
            return
        c = np.asarray(RASTER_CENTRE)
        u = to_unit(vps)
        span = max(float(h.max() - h.min()), 1e-9)
        # yellow where the turn is expected to leave the least entropy
        colours = colour_map(1.0 - (h - h.min()) / span)
        if len(u) > 1:
            cos = np.clip(u @ u.T, -1, 1) - 2 * np.eye(len(u))
            spacing = float(np.median(np.arccos(cos.max(axis=1))))
        else:
            spacing = 0.3
        self._node("/recognition/raster", lambda name: scene.add_point_cloud(
            name, points=(c + SPHERE_RADIUS * u).astype(np.float32), colors=colours,
            point_size=float(np.clip(0.85 * SPHERE_RADIUS * spacing, 0.002, 0.03)),
            point_shape="square"))
        self._node("/recognition/raster_sphere", lambda name: scene.add_icosphere(
            name, radius=SPHERE_RADIUS * 0.97, color=(235, 235, 235), opacity=0.6, position=_xyz(c)))
        self._node("/recognition/raster_label", lambda name: scene.add_label(
            name, f"expected entropy after the turn\n{h.min():.2f} (yellow) .. {h.max():.2f} nats",
            position=_xyz(c - (0, 0, SPHERE_RADIUS + 0.01)), anchor="top-center",
            font_screen_scale=0.8))
        marks = []
        if current is not None:
            marks.append(("current", current, (20, 20, 20)))
        if cands:
            marks.append(("proposal", cands[0]["viewpoint"], (230, 40, 30)))
        for what, vp, colour in marks:
            p = c + 1.08 * SPHERE_RADIUS * to_unit(np.asarray(vp, float))
            self._node(f"/recognition/raster_{what}", lambda name, p=p, colour=colour:
                       scene.add_icosphere(name, radius=0.005, color=colour, position=_xyz(p)))

    def _draw_in_hand(self, scene_json: dict[str, Any] | None) -> None:
        if not self._changed("in_hand", repr(scene_json)):
            return
        scene = self.server.scene
        self._drop(*[n for n in self._nodes if n.startswith("/in_hand/")])
        if not scene_json:
            return
        T_obj = np.asarray(scene_json["T_world_object"], float)
        T_hand = np.asarray(scene_json["T_world_hand"], float)
        T_cam = np.asarray(scene_json["T_world_camera"], float)
        from scipy.spatial.transform import Rotation

        for i, p in enumerate(scene_json.get("panels") or []):
            R = T_obj[:3, :3] @ Rotation.from_euler("z", float(p["yaw"])).as_matrix()
            pos = T_obj[:3, :3] @ np.asarray(p["centre"], float) + T_obj[:3, 3]
            half = np.asarray(p["half_extents"], float)
            rgb = tuple(int(round(255 * float(x))) for x in p["rgb"])
            if p["shape"] == "cylinder":
                import trimesh

                mesh = trimesh.creation.cylinder(radius=float(half[0]), height=2 * float(half[2]), sections=24)
                self._node(f"/in_hand/panel_{i}", lambda name, mesh=mesh, R=R, pos=pos, rgb=rgb:
                           scene.add_mesh_simple(name, np.asarray(mesh.vertices, np.float32),
                                                 np.asarray(mesh.faces, np.uint32), color=rgb,
                                                 wxyz=_wxyz(R), position=_xyz(pos)))
            else:
                self._node(f"/in_hand/panel_{i}", lambda name, R=R, pos=pos, rgb=rgb, half=half:
                           scene.add_box(name, color=rgb, dimensions=_xyz(2 * half),
                                         wxyz=_wxyz(R), position=_xyz(pos)))
        # the hand: its axes at the wrist pivot and a grey stalk to the object
        self._node("/in_hand/hand", lambda name: scene.add_frame(
            name, axes_length=0.03, axes_radius=0.0015, wxyz=_wxyz(T_hand), position=_xyz(T_hand[:3, 3])))
        stalk = T_obj[:3, 3] - T_hand[:3, 3]
        if np.linalg.norm(stalk) > 1e-6:
            self._node("/in_hand/wrist", lambda name: scene.add_arrows(
                name, points=np.stack([T_hand[:3, 3], T_obj[:3, 3]])[None].astype(np.float32),
                colors=(120, 120, 120), shaft_radius=0.006, head_radius=0.006, head_length=0.001))
        self._node("/in_hand/camera", lambda name: scene.add_camera_frustum(
            name, fov=float(np.deg2rad(scene_json.get("fov_deg", 24.0))), aspect=1.0, scale=0.05,
            thickness=0.0015, color=(150, 175, 215), wxyz=_wxyz(T_cam), position=_xyz(T_cam[:3, 3])))
        self._node("/in_hand/camera_label", lambda name: scene.add_label(
            name, "head camera", position=_xyz(T_cam[:3, 3] + (0, 0, 0.03)), font_screen_scale=0.8))
        if scene_json.get("object"):
            self._node("/in_hand/object_label", lambda name: scene.add_label(
                name, f"in the hand: {scene_json['object']}",
                position=_xyz(T_obj[:3, 3] - (0, 0, 0.1)), anchor="top-center", font_screen_scale=0.8))


def _aim(client: Any, eye: tuple[float, float, float], target: tuple[float, float, float]) -> None:
    """Point one page's camera from `eye` at `target` (robot frame, metres), z up."""
    with client.atomic():
        client.camera.position = eye  # viser moves the look-at along: set it after
        client.camera.look_at = target
        client.camera.up_direction = CAMERA_UP


def _same(a: Any, b: Any) -> bool:
    """Equality of layer keys (bytes, tuples, lists, strings, arrays)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(a, b))
    try:
        return bool(a == b)
    except ValueError:
        return False
