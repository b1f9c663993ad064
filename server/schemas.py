"""Request and response models of the REST API (the page's code is written against these).

Inputs forbid unknown fields and refuse NaN and infinity, so nothing that could poison a later
read ever reaches the store. Outputs are separate models: what the server promises to send.
Part ids are the indices of the interaction log and never change; directions are unit vectors
in the robot frame; viewpoints are [elevation, azimuth] in degrees.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints

Kind = Literal["segmentation", "recognition"]
Mode = Literal["manual", "auto", "paused"]
StepSource = Literal["approve", "override", "policy", "rescan", "import"]
#: A ground-truth label: an object number or name (strings are trimmed, 1..64 characters).
Label = Annotated[int, Field(ge=-(2**31), le=2**31 - 1)] | Annotated[
    str, StringConstraints(strip_whitespace=True, min_length=1, max_length=64)
]
ProposalId = Annotated[str, StringConstraints(min_length=1, max_length=64)]
SceneName = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_.:-]{1,64}$")]
Seed = Annotated[int, Field(ge=0, le=2**32 - 1)]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, str_max_length=4096)


class _Out(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


# ---------------------------------------------------------------------------------- inputs


class SessionCreate(_In):
    """A new session. Its scene is checked at once (422 for one the robot would not build);
    the robot then starts in the background."""

    kind: Kind = "segmentation"
    scene: SceneName | None = None
    #: recognition: the object set (built-in or uploaded), the same as `scene`
    objects: SceneName | None = None
    seed: Seed | None = None
    mode: Mode = "manual"


class ProposalDecision(_In):
    """Approve or reject exactly this proposal (its id ties it to the state it was made for)."""

    proposal_id: ProposalId


class Override(_In):
    """The operator's own action.

    segmentation: `part` (an id) and optionally `direction` (unit vector, robot frame; default
    into the part's visible surface, against its estimated outward normal). recognition:
    `viewpoint` [elevation, azimuth] in degrees, the elevation the polar angle of
    `core.recognition.view_sphere` (0..180, 0 along the hand's z axis).
    """

    part: Annotated[int, Field(ge=0, le=1_000_000)] | None = None
    direction: tuple[float, float, float] | None = None
    viewpoint: tuple[
        Annotated[float, Field(ge=0.0, le=180.0, description="elevation: polar angle, degrees")],
        Annotated[float, Field(ge=-360.0, le=360.0, description="azimuth, degrees")],
    ] | None = None


class ModeChange(_In):
    mode: Mode


class GroundTruthUpdate(_In):
    """segmentation: `labels` {"<part id>": label or null (null removes)} merged into what is
    there; recognition: `object`, the name of the object in the hand."""

    labels: dict[Annotated[str, StringConstraints(pattern=r"^[0-9]{1,7}$")], Label | None] | None = (
        Field(default=None, max_length=10_000)
    )
    object: Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=64)] | None = None


class ViewFocus(_In):
    """Which session the 3-D view shows."""

    session_id: Annotated[str, StringConstraints(pattern=r"^[0-9a-f]{1,32}$")]
    #: how parts are coloured: posterior samples, the consensus, uncertainty, or the pair
    #: probability with the selected part
    colouring: Literal["samples", "consensus", "uncertainty", "pair"] | None = None
    #: show the state after this many actions (a replay) instead of the live one
    at: Annotated[int, Field(ge=0, le=100_000)] | None = None


# --------------------------------------------------------------------------------- outputs


class Message(_Out):
    detail: str


class VisualPriorOut(_Out):
    """A visual prior learned from labelled sessions. The paper's clue (Sec. III-D, `clue`
    "compact"): part positions of an object are N(phi, sigma I) on the table plane,
    phi ~ N(0, v I); sigma and v are variances. The shape clue ("shape", not in the paper):
    each object its own covariance Sigma ~ inverse-Wishart(psi I, nu0), phi ~ N(0, Sigma/k0)."""

    clue: Literal["compact", "shape"] = "compact"
    sigma: float | None = Field(None, description="spread of an object's parts, m^2 (compact)")
    v: float | None = Field(None, description="spread of objects on the table, m^2 (compact)")
    k0: float | None = Field(None, description="shape: how tightly objects keep to the centre")
    nu0: float | None = Field(None, description="shape: degrees of freedom of the covariance")
    psi: float | None = Field(None, description="shape: scale of the covariance, m^2")
    weight: float = Field(1.0, description="multiplies the clue's log-likelihood (1: as the "
                                           "paper; chosen on labelled pushes with weigh)")
    weight_scores: dict[str, float] | None = Field(
        None, description="mean pair log score of each weight tried (with weigh)")
    scenes: int = Field(description="labelled scenes it was learned from")
    sessions: list[str] = Field(default_factory=list, description="those sessions' ids")
    at: float = Field(description="when it was learned, seconds since the epoch")


class LearnPriorIn(_In):
    """Which clue to learn: the paper's ("compact", default) or each object its own shape;
    with `weigh`, also the weight of its log-likelihood, chosen on the labelled sessions that
    have pushes (not in the paper)."""

    clue: Literal["compact", "shape"] = "compact"
    weigh: bool = False


class VisualPriorState(_Out):
    """The newest learned visual prior (what new segmentation sessions use), or null."""

    prior: VisualPriorOut | None


class SceneOut(_Out):
    name: str
    source: Literal["built-in", "file", "uploaded"]
    objects: int | None = Field(None, description="objects in the scene (files: as listed)")
    uploaded_by: str | None = None


class BranchOrigin(_Out):
    session: str
    at: int


class AuditEntry(_Out):
    at: float = Field(description="seconds since the epoch")
    operator: str | None = Field(description="the operator's name; 'auto' for the session's own "
                                             "loop, 'anonymous' for a stop without a token")
    act: str
    proposal_id: str | None
    detail: Any = None


class Branch(_In):
    """Branch a new session from the state after `at` actions."""

    at: Annotated[int, Field(ge=0, le=100_000)]


class WhoAmI(_Out):
    operator: str


class CompareOut(_Out):
    """Fowlkes-Mallows per step (index 0: before any action) of each method on the session's
    log against its labels (null where fewer than two labelled parts are born)."""

    steps: list[int]
    methods: dict[str, list[float | None]]
    labelled: int


class SessionOut(_Out):
    """One session's state."""

    id: str
    kind: Kind
    scene: str | None
    seed: int
    mode: Mode
    stopped: bool = Field(description="the latched stop is set; only reset (with the token) clears it")
    stop_reason: str | None
    n_steps: int = Field(description="actions done (pushes or rotations); rescans not counted")
    n_parts: int = Field(description="parts known so far (0 before the robot first looked)")
    source: Literal["robot", "import"]
    robot_started: bool
    status: Literal["idle", "starting", "thinking", "acting", "error"]
    error: str | None
    labelled: int
    operator_pages: int
    created: float = Field(description="seconds since the epoch")
    branched_from: BranchOrigin | None = Field(
        default=None, description="the session and step this one was branched from")
    visual_prior: VisualPriorOut | None = Field(
        default=None, description="the spatial clue this session's sampler uses (fixed when it was made)")


class PlanOut(_Out):
    """A planned push, executed exactly as planned when its proposal is approved."""

    start: list[float] = Field(description="the rod tip before the push, m, robot frame")
    direction: list[float] = Field(description="unit, in the table plane, robot frame")
    distance: float = Field(description="how far the rod travels from start, m")


class Candidate(_Out):
    """A possible action with its expected information gain (mutual information, nats).

    segmentation: `part` and its planned push (`plan`; `direction` repeats the plan's);
    recognition: `viewpoint` [elevation (polar, 0..180), azimuth] degrees."""

    part: int | None = None
    plan: PlanOut | None = None
    direction: list[float] | None = None
    viewpoint: list[float] | None = None
    gain: float
    gain_se: float | None = Field(None, description="segmentation: the gain's Monte Carlo "
                                                    "standard error, nats")


class StopOut(_Out):
    """The stopping rule: `done` when no push is expected to gain more than `threshold` nats
    (each push judged by gain + 2 standard errors, `bound` the largest)."""

    done: bool
    part: int | None
    gain: float
    se: float
    bound: float
    threshold: float


class FailedProposal(_Out):
    proposal_id: str
    target: Candidate
    reason: str | None = Field(description="why the robot did not execute it")


class ProposalOut(_Out):
    proposal_id: str
    session_id: str
    made_at_step: int = Field(description="n_steps when it was made; stale once a step is done")
    target: Candidate
    alternatives: list[Candidate] = Field(description="the runners-up, best first")
    status: Literal["open", "used", "rejected", "stale", "failed"]
    reason: str | None = Field(None, description="why it failed (status failed)")
    failed: list[FailedProposal] = Field(
        default_factory=list,
        description="the proposals of this state the robot refused or failed on, newest first")
    done: StopOut | None = Field(None, description="segmentation: the stopping rule's verdict")


class KnnGuess(_Out):
    """The vision-only kNN baseline's guess (k = 3, every view so far): the object and its
    probability under the baseline."""

    object: str
    probability: float


class StepOut(_Out):
    t: int = Field(description="0-based index of this entry in the session's step list")
    source: StepSource
    action: int | None = Field(description="pushed part (segmentation) or None (rescan)")
    viewpoint: list[float] | None = None
    direction: list[float] | None = None
    plan: PlanOut | None = Field(None, description="segmentation: the push executed")
    observed: list[int | None] = Field(description="1 moved, 0 still, null not seen")
    new_parts: list[int]
    proposal_id: str | None
    operator: str | None = Field(None, description="who did it ('auto': the session's own loop)")
    at: float
    probabilities: list[float] | None = Field(None, description="recognition: P(object) after it")
    entropy: float | None = Field(None, description="recognition: entropy of P(object), nats")
    knn: KnnGuess | None = Field(None, description="recognition: the kNN baseline's guess after it")


class StepResult(_Out):
    session: SessionOut
    step: StepOut


class PartOut(_Out):
    id: int
    centre: list[float] | None
    normal: list[float] | None
    reachable: bool = Field(description="a push is planned for it (`plan`)")
    plan: PlanOut | None = None
    found: bool = Field(description="found in the latest observation (a push's or a rescan's)")
    born: int
    label: int | str | None
    consensus: int | None
    uncertainty: float | None


class PartsOut(_Out):
    parts: list[PartOut]
    unlabelled: int


class GroundTruthOut(_Out):
    labels: dict[str, int | str] = Field(description="part id -> label, labelled parts only")
    object: str | None = None
    undo: int = Field(description="labelling acts that can be undone (the history is stored)")
    redo: int = Field(description="undone labelling acts that can be redone")


class QualityOut(_Out):
    """Quality per step, index 0 = before any action.

    segmentation: Fowlkes-Mallows (Eq. 4) of the posterior after each log prefix against the
    labels, over the parts labelled and born by then (null without two labelled parts);
    `entropy` is the mean per-part uncertainty of that posterior. recognition: the true
    object's probability and the entropy of P(object), in nats."""

    kind: Kind
    steps: list[int]
    fowlkes_mallows: list[float | None] | None = None
    true_probability: list[float | None] | None = None
    entropy: list[float | None]
    labelled: int


class ConfigOut(_Out):
    version: str
    viser_url: str | None
    robot: str
    kinds: list[Kind]
    max_live_sessions: int


class LoopLagOut(_Out):
    samples: int
    p50_ms: float
    p99_ms: float
    max_ms: float


class HealthOut(_Out):
    ok: bool
    sessions: int
    loop_lag: LoopLagOut = Field(description="lateness of a 10 ms timer on the server's event loop")


def finite_or_none(x: Any) -> float | None:
    """A float for JSON, None where a computation produced NaN or infinity."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if v == v and v not in (float("inf"), float("-inf")) else None
