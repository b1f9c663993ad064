"""The episode protocols the server's sessions and the benchmarks drive.

Every method may be called in another process (`server.robot_process`): arguments and
results are the plain dataclasses of `robots.episodes.types`. A `ValueError` is a refusal
(the request was wrong: an unknown part, a push outside the workspace), and nothing moved;
any other exception is a failure of the robot. `stop()` may be called from another thread
while a motion runs: the motion halts, and the call it interrupted raises.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from robots.episodes.types import (
    FirstLook,
    Particles,
    PartsView,
    PlannedPush,
    PushOutcome,
    RecognitionBelief,
    ViewCandidate,
)


@runtime_checkable
class SegmentationEpisode(Protocol):
    """Push to segment (van Hoof et al. 2014): a scene cut into tracked parts.

    Task: observe, cut the scene into parts, push a part, report which parts moved.
    Randomizations: the scene's layout and the tracker's RANSAC samples, from the seed.
    Success: none of its own; quality is judged on the interaction log against
    `ground_truth()` (evaluation only)."""

    def reset(self) -> FirstLook:
        """Build the scene (simulator), observe, cut into parts."""
        ...

    def parts(self) -> PartsView:
        """The parts of the latest observation with a planned push for each."""
        ...

    def plan(self, part: int, direction: np.ndarray | None = None) -> PlannedPush:
        """The push of `part`: into its visible surface (against its outward normal), or along
        `direction` (unit, robot frame). ValueError if there is none."""
        ...

    def push(self, plan: PlannedPush) -> PushOutcome:
        """Execute exactly `plan` (checked again first: ValueError and nothing moves if the
        part is unknown or not found, or the push leaves the workspace), observe, track."""
        ...

    def rescan(self) -> PushOutcome:
        """The scene was changed by hand: observe again; `action` is None."""
        ...

    def ground_truth(self) -> list[Any]:
        """The object label of every part (None where unknown); evaluation only."""
        ...

    def save_scene(self) -> dict[str, Any]: ...
    def restore_scene(self, state: dict[str, Any]) -> None: ...
    def stop(self) -> None: ...
    def reset_stop(self) -> None: ...
    def close(self) -> None: ...


@runtime_checkable
class RecognitionEpisode(Protocol):
    """Turn to recognise (Browatzki et al. 2012): one object in the hand.

    Task: look, turn the object to a viewpoint, update P(object).
    Randomizations: which object is held, its turn in the hand, the start viewpoint.
    Success: `ground_truth()` is the most probable object (evaluation only)."""

    def reset(self) -> RecognitionBelief: ...
    def candidates(self) -> list[ViewCandidate]:
        """Viewpoints ranked by the planner, best first."""
        ...
    def rotate(self, viewpoint: np.ndarray) -> RecognitionBelief:
        """Turn to `viewpoint` [elevation (polar, 0..180), azimuth] degrees, look, update.
        ValueError for a viewpoint it cannot reach."""
        ...
    def particles(self) -> Particles: ...
    def ground_truth(self) -> str: ...
    def save_scene(self) -> dict[str, Any]: ...
    def restore_scene(self, state: dict[str, Any]) -> None: ...
    def stop(self) -> None: ...
    def reset_stop(self) -> None: ...
    def close(self) -> None: ...
