"""One recognition run: the particle filter, the planner and the stopping rule together
(Alg. 1 with Sec. V-B and VI), driven by whoever moves the object.

The driver (a benchmark trial, the server's episode) calls `start` with the first view, then
alternately `propose` (the next viewpoint, hand frame) and `observe` (the view taken at the
*measured* viewpoint it reached: the action given to the filter is the measured change, as
proprioception reports it). The run is done at entropy < `stop_entropy` or after
`max_iterations` observations after the first.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from core.recognition import particle_filter as pf
from core.recognition.planners import PlannerConfig, PlanningMaps, Proposal, plan
from core.recognition.view_map import ViewMaps
from core.recognition.view_sphere import PAPER_REGION, ViewRegion


@dataclass(frozen=True)
class RecognitionConfig:
    """filter / planner: their settings; region: where the planner may send the hand;
    max_iterations and stop_entropy (nats): the paper's 15 and 0.1."""

    filter: pf.FilterConfig = field(default_factory=pf.FilterConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    region: ViewRegion = field(default_factory=lambda: PAPER_REGION)
    max_iterations: int = 15
    stop_entropy: float = 0.1

    def __post_init__(self) -> None:
        if self.max_iterations < 0 or self.stop_entropy < 0:
            raise ValueError("max_iterations and stop_entropy must be non-negative")


@dataclass(frozen=True)
class Iteration:
    """What one observation gave: the measured viewpoint (2,) degrees (hand frame), the
    action (2,) that led there (zeros for the first view), P(object) (K,), entropy (nats)."""

    viewpoint: np.ndarray
    action: np.ndarray
    probabilities: np.ndarray
    entropy: float


class Recogniser:
    """A recognition run against one library's maps.

    maps: the stacked view-estimate maps; pmaps: their projection for planning (built if not
    given; share one across runs of a library, it costs an SVD).
    """

    def __init__(self, maps: ViewMaps, config: RecognitionConfig | None = None,
                 pmaps: PlanningMaps | None = None) -> None:
        self.maps = maps
        self.config = config or RecognitionConfig()
        self.pmaps = pmaps if pmaps is not None else PlanningMaps(maps)
        self.state: pf.FilterState | None = None
        self.history: list[Iteration] = []

    @property
    def started(self) -> bool:
        return self.state is not None

    @property
    def iterations(self) -> int:
        """Observations after the first."""
        return max(0, len(self.history) - 1)

    @property
    def done(self) -> bool:
        if not self.history:
            return False
        return (self.history[-1].entropy < self.config.stop_entropy
                or self.iterations >= self.config.max_iterations)

    @property
    def probabilities(self) -> np.ndarray:
        if not self.history:
            raise ValueError("no observation yet")
        return self.history[-1].probabilities

    def start(self, rng: np.random.Generator, z0: np.ndarray, viewpoint_deg: np.ndarray) -> Iteration:
        """Initialise on the first view z0 (D,) taken at the measured viewpoint (2,)."""
        self.state, info = pf.init(rng, z0, self.maps, self.config.filter)
        it = Iteration(np.asarray(viewpoint_deg, float).copy(), np.zeros(2), info.probabilities, info.entropy)
        self.history = [it]
        return it

    def propose(self, rng: np.random.Generator) -> Proposal:
        """The planner's next viewpoint (hand frame) from the last measured one."""
        if self.state is None:
            raise ValueError("start the run with a first view before planning")
        return plan(rng, self.state, self.history[-1].viewpoint, self.config.region, self.pmaps,
                    self.config.filter, self.config.planner)

    def observe(self, rng: np.random.Generator, viewpoint_deg: np.ndarray, z: np.ndarray) -> Iteration:
        """Fold in the view z (D,) taken at the measured viewpoint (2,) degrees."""
        if self.state is None:
            raise ValueError("start the run with a first view before observing")
        vp = np.asarray(viewpoint_deg, float)
        if vp.shape != (2,) or not np.all(np.isfinite(vp)):
            raise ValueError(f"a viewpoint is a finite (elevation, azimuth) pair, got {viewpoint_deg!r}")
        action = pf.viewpoint_change(self.history[-1].viewpoint, vp)
        self.state, info = pf.step(rng, self.state, action, z, self.maps, self.config.filter)
        it = Iteration(vp.copy(), action, info.probabilities, info.entropy)
        self.history.append(it)
        return it
