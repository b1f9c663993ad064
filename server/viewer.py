"""The live 3-D view: a viser scene of the focused session.

What it shows (one session at a time, the focused one):
- the part clouds, coloured by one posterior sample, cycling through the samples (so the
  operator sees what the sampler is unsure of), or by the consensus, or shaded by per-part
  uncertainty (blue certain, red uncertain);
- a small clickable sphere at every part's centre: viser's point clouds raise no click
  events, so the spheres are the picking handles; a click selects that part on the page,
  and a shift-drag rectangle selects every part whose centre it encloses (projected with the
  client's camera on the server);
- the proposed push as an arrow from its planned start along its planned direction (the
  push the robot executes on approval), labelled with its expected information gain, and
  the runners-up as thinner grey arrows;
- the robot base frame and, when the episode reports them, the camera frustums;
- for recognition sessions, the view sphere with particles coloured by object hypothesis
  and sized by weight (when the session supplies them, see `Snapshot.particles`).

Threads, and how work moves between them (nothing is shared without a hand-off):
- uvicorn's event loop owns the sessions. It calls `Viewer._on_event` (a session listener)
  which takes a `Snapshot` of the session (cheap: references to arrays the session replaces,
  never mutates) and hands it to the drawing thread through `_latest` under `_lock` plus the
  `_dirty` event.
- the drawing thread (`nudge-viewer`) is the only one that calls viser's scene API. It draws
  the latest snapshot and, between snapshots, advances the sample colouring.
- viser runs its own event loop in its own thread and runs click callbacks in its thread
  pool. A click is passed back to uvicorn's loop with `loop.call_soon_threadsafe`, where the
  session publishes a "selection" event to the operator pages. The 3-D view never acts:
  moving the robot or labelling goes through REST with the operator token.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

log = logging.getLogger("nudge.viewer")

Colouring = Literal["samples", "consensus", "uncertainty"]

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
#: nice value of the drawing thread (it yields to the thread serving requests)
DRAW_NICE = 5
#: where the view sphere of recognition sessions is drawn (metres, robot frame)
VIEW_SPHERE_CENTRE = (0.0, 0.0, 0.4)


@dataclass(frozen=True, eq=False)
class Snapshot:
    """What the view needs of a session, taken on uvicorn's loop.

    clouds: per part (M_i, 3) float32 metres, robot frame (empty list if the episode gives none);
    centres: (N, 3) metres; samples: (S, N) posterior samples of the labels; consensus (N,);
    uncertainty (N,) in [0, 1]; arrows: the proposed push first, then the runners-up, each
    (part, planned start (3,) m, direction (3,) unit, gain in nats); cameras: (C, 4, 4)
    T_robot_camera;
    particles: recognition only, (P, 3) unit viewpoints, (P,) object index, (P,) weights."""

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


def snapshot_of(session: Any, selected: int | None = None) -> Snapshot:
    """A Snapshot of a `server.sessions.Session` (call on the loop that owns the session)."""
    n = session.n_parts
    view = getattr(session, "view", None)
    log_ = getattr(session, "log", None)
    centres = np.zeros((n, 3))
    if view is not None and view.n_parts:
        c = np.asarray(view.centres, float).reshape(-1, 3)[:n]
        centres[: len(c)] = c
    elif log_ is not None and log_.positions is not None:
        centres = np.asarray(log_.positions, float)
    clouds = [np.asarray(c, np.float32).reshape(-1, 3) for c in getattr(session, "clouds", ())][:n]
    b = getattr(session, "belief", None)
    if b is not None and len(b.consensus) == n:
        samples, consensus, unc = b.samples, b.consensus, np.nan_to_num(b.uncertainty, nan=1.0)
    else:
        samples = np.arange(n)[None, :]
        consensus = np.arange(n)
        unc = np.ones(n)
    arrows: list[tuple[int, np.ndarray, np.ndarray, float]] = []
    prop = session.proposal
    if session.kind == "segmentation" and prop is not None and prop.status == "open":
        for cand in prop.ranked[prop.index : prop.index + 1 + session.settings.alternatives]:
            part, plan = cand.get("part"), cand.get("plan")
            if part is None or plan is None or not 0 <= part < n:
                continue
            d = np.asarray(plan["direction"], float)
            arrows.append((int(part), np.asarray(plan["start"], float),
                           d / max(float(np.linalg.norm(d)), 1e-9), float(cand["gain"])))
    cams = None if view is None or not len(view.cameras) else np.asarray(view.cameras, float)
    particles = getattr(session, "view_particles", None)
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
        cameras=None if cams is None else cams.reshape(-1, 4, 4),
        particles=particles() if callable(particles) else None,
        selected=selected,
        labels=dict(session.labels),
    )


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
    """(N, 3) uint8 colour of every part for this colouring (and sample index)."""
    n = len(snap.centres)
    if colouring == "uncertainty":
        u = np.clip(snap.uncertainty, 0.0, 1.0)[:, None]
        cold, hot = np.array([40, 90, 220.0]), np.array([230, 40, 30.0])
        out = ((1 - u) * cold + u * hot).astype(np.uint8)
    else:
        labels = snap.consensus if colouring == "consensus" or len(snap.samples) == 0 else (
            snap.samples[sample % len(snap.samples)]
        )
        out = PALETTE[np.asarray(labels, np.int64)[:n] % len(PALETTE)]
    if snap.selected is not None and 0 <= snap.selected < n:
        out = out.copy()
        out[snap.selected] = SELECTED
    return out


class Viewer:
    """The viser scene publisher (see the module docstring for the threads)."""

    def __init__(self, host: str, port: int, manager: Any, *, cycle_s: float = 0.8) -> None:
        self.host = host
        self.requested_port = port
        self.manager = manager
        self.cycle_s = cycle_s
        self.colouring: Colouring = "samples"
        self.focused: str | None = None
        self.selected: dict[str, int | None] = {}
        self.server: Any = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._lock = threading.Lock()
        self._latest: Snapshot | None = None
        self._dirty = threading.Event()
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None
        self._drawn: Snapshot | None = None
        self._cloud: Any = None
        self._offsets: np.ndarray = np.zeros(1, np.int64)
        self._handles: list[Any] = []
        self._particle_clouds: list[Any] = []
        self._framed: str | None = None  # the session the camera was last aimed at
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
        self.server.initial_camera.position = (0.55, -0.75, 0.6)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.0)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        self._draw_base()
        gui = self.server.gui.add_dropdown(
            "colouring", ("samples", "consensus", "uncertainty"), initial_value=self.colouring
        )

        @gui.on_update
        def _(_: Any) -> None:  # viser's thread pool: display only, no data changes
            self.set_colouring(gui.value)  # type: ignore[arg-type]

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

    def stop(self) -> None:
        self._closing.set()
        self._dirty.set()
        if self._thread is not None:
            self._thread.join(5)
        if self.server is not None:
            self.server.stop()

    def focus(self, session: Any) -> None:
        """Show this session (on uvicorn's loop)."""
        self.focused = session.id
        self._take(session)

    def set_colouring(self, colouring: Colouring) -> None:
        """Thread-safe: the drawing thread picks it up at its next frame."""
        if colouring not in ("samples", "consensus", "uncertainty"):
            raise ValueError(f"unknown colouring {colouring!r}")
        self.colouring = colouring
        self._dirty.set()

    def _on_event(self, session: Any, event: dict[str, Any]) -> None:
        if event.get("type") == "deleted":
            if self.focused == session.id:
                self.focused = None
                with self._lock:
                    self._latest = None
                self._dirty.set()
            return
        if self.focused is None:
            self.focused = session.id  # the first session that does something is shown
        # state changes ("session": thinking, acting, ...) do not change the scene: no redraw
        if session.id == self.focused and event.get("type") in ("step", "belief", "proposal", "labels"):
            self._take(session)

    def _take(self, session: Any) -> None:
        snap = snapshot_of(session, self.selected.get(session.id))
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
                    if self.colouring == "samples" and self._drawn is not None and len(self._drawn.samples) > 1:
                        self._sample += 1
                        self._recolour(self._drawn)
            except Exception:  # a drawing error must not end the view
                log.exception("drawing the 3-D view")

    def _draw(self, snap: Snapshot | None) -> None:
        scene = self.server.scene
        old = self._drawn
        if snap is None:
            if old is not None:
                scene.reset()
                self._cloud, self._handles, self._drawn = None, [], None
                self._particle_clouds = []
                self._draw_base()
            return
        if old is not None and old.session_id != snap.session_id:
            # another session's drawing (frustums, arrows, particles) must not stay on screen
            scene.reset()
            self._cloud, self._handles, self._drawn = None, [], None
            self._particle_clouds = []
            self._draw_base()
            old = None
        same_geometry = (
            old is not None
            and old.session_id == snap.session_id
            and len(old.clouds) == len(snap.clouds)
            and all(a is b for a, b in zip(old.clouds, snap.clouds, strict=True))
            and len(old.centres) == len(snap.centres)
        )
        if not same_geometry:
            same_parts = (
                old is not None
                and old.session_id == snap.session_id
                and len(old.centres) == len(snap.centres) == len(self._handles)
            )
            if same_parts:
                self._move_geometry(snap)  # after a push: move what moved, rebuild nothing
            else:
                self._draw_geometry(snap)
        self._drawn = snap
        self._recolour(snap)
        self._draw_arrows(snap)
        self._draw_cameras(snap)
        self._draw_particles(snap)

    def _frame_scene(self, snap: Snapshot, old: Snapshot | None) -> None:
        """Aim the camera at the parts: for pages opened from now on, and, when the view
        switches to another session, for the pages open now (not on every redraw: an
        operator who turned the view keeps it)."""
        if len(snap.centres) == 0:
            return
        centre = tuple(float(x) for x in np.mean(snap.centres, axis=0))
        eye = (centre[0] + 0.45, centre[1] - 0.6, centre[2] + 0.5)
        self.server.initial_camera.look_at = centre
        self.server.initial_camera.position = eye
        if self._framed != snap.session_id:
            self._framed = snap.session_id
            for client in self.server.get_clients().values():
                client.camera.position = eye
                client.camera.look_at = centre

    def _draw_base(self) -> None:
        """The robot's base frame and the table grid (robot frame, metres)."""
        self.server.scene.add_frame("/robot", axes_length=0.1, axes_radius=0.004)
        self.server.scene.add_grid("/table", width=1.2, height=1.2, cell_size=0.1, position=(0, 0, 0))

    def _move_geometry(self, snap: Snapshot) -> None:
        """Same parts, new poses: update the cloud's points and the handles' positions (a
        few messages instead of removing and re-adding every node)."""
        for h, c in zip(self._handles, snap.centres, strict=True):
            if np.linalg.norm(np.asarray(h.position) - c) > 1e-3:
                h.position = tuple(float(x) for x in c)
        sizes = np.array([len(c) for c in snap.clouds], np.int64)
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        if not snap.clouds:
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
        self._frame_scene(snap, self._drawn)
        scene = self.server.scene
        for h in self._handles:
            h.remove()
        self._handles = []
        if snap.clouds:
            sizes = np.array([len(c) for c in snap.clouds], np.int64)
            self._offsets = np.concatenate([[0], np.cumsum(sizes)])
            points = np.concatenate(snap.clouds, axis=0) if sizes.sum() else np.zeros((0, 3), np.float32)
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
                f"/parts/handle_{i}", radius=0.012, color=(230, 230, 230), position=tuple(float(x) for x in c)
            )

            def clicked(_: Any, part: int = i) -> None:  # viser's thread pool
                assert self.loop is not None
                self.loop.call_soon_threadsafe(self._select_on_loop, sid, part)

            h.on_click(clicked)
            self._handles.append(h)

    def _recolour(self, snap: Snapshot) -> None:
        colours = part_colours(snap, self.colouring, self._sample)
        for i, h in enumerate(self._handles):
            # one message per changed handle only: most parts keep their colour
            if i < len(colours) and tuple(h.color) != tuple(int(x) for x in colours[i]):
                h.color = tuple(int(x) for x in colours[i])
        if self._cloud is not None and len(self._offsets) > 1:
            per_point = np.repeat(colours[: len(self._offsets) - 1], np.diff(self._offsets), axis=0)
            self._cloud.colors = per_point
        self.updates += 1

    def _draw_arrows(self, snap: Snapshot) -> None:
        scene = self.server.scene
        if not snap.arrows:
            scene.add_arrows("/proposal/arrows", points=np.zeros((0, 2, 3)), colors=(0, 0, 0), visible=False)
            scene.add_label("/proposal/gain", "", visible=False)
            return
        segs, cols = [], []
        for rank, (_part, start, d, _gain) in enumerate(snap.arrows):
            # from where the rod starts to where the planned push ends
            length = 0.10 if rank == 0 else 0.07
            segs.append([start, start + length * d])
            cols.append([255, 60, 0] if rank == 0 else [170, 170, 170])
        scene.add_arrows(
            "/proposal/arrows", points=np.asarray(segs, np.float32), colors=np.asarray(cols, np.uint8),
            shaft_radius=0.004, head_radius=0.01, head_length=0.02,
        )
        part, start, d, gain = snap.arrows[0]
        scene.add_label(
            "/proposal/gain", f"push {part}: {gain:.3f} nats",
            position=tuple(float(x) for x in start - 0.02 * d),
        )

    def _draw_cameras(self, snap: Snapshot) -> None:
        if snap.cameras is None:
            return
        from scipy.spatial.transform import Rotation

        for k, T in enumerate(snap.cameras):
            xyzw = Rotation.from_matrix(T[:3, :3]).as_quat()
            self.server.scene.add_camera_frustum(
                f"/cameras/{k}", fov=1.0, aspect=4 / 3, scale=0.05, color=(40, 40, 40),
                wxyz=(xyzw[3], xyzw[0], xyzw[1], xyzw[2]), position=tuple(T[:3, 3]),
            )

    def _draw_particles(self, snap: Snapshot) -> None:
        if snap.particles is None:
            for h in self._particle_clouds:
                h.remove()
            self._particle_clouds = []
            return
        dirs, objs, w = snap.particles
        radius = 0.15
        if not self._particle_clouds:
            self._particle_clouds.append(
                self.server.scene.add_icosphere(
                    "/recognition/view_sphere", radius=radius, color=(120, 120, 120),
                    wireframe=True, opacity=0.3, position=VIEW_SPHERE_CENTRE,
                )
            )
        size = 0.003 + 0.009 * np.sqrt(np.asarray(w, float) / max(float(np.max(w)), 1e-12))
        # viser point clouds have one size: bin particles by weight into a few clouds
        bins = np.digitize(size, np.quantile(size, [0.25, 0.5, 0.75]))
        del self._particle_clouds[1:]
        for b in range(4):
            sel = bins == b
            h = self.server.scene.add_point_cloud(
                f"/recognition/particles_{b}",
                points=(radius * np.asarray(dirs, float)[sel] + np.asarray(VIEW_SPHERE_CENTRE)).astype(np.float32),
                colors=PALETTE[np.asarray(objs, np.int64)[sel] % len(PALETTE)],
                point_size=float(size[sel].mean()) if sel.any() else 0.005,
                point_shape="circle",
            )
            self._particle_clouds.append(h)
