"""The visual prior learned from the operators' labels (Sec. III-D): read it, learn it anew."""

from __future__ import annotations

from fastapi import APIRouter

from server.deps import ManagerDep, Operator
from server.schemas import LearnPriorIn, VisualPriorState

router = APIRouter(tags=["visual prior"])


@router.get("/api/visual-prior", response_model=VisualPriorState)
async def get_visual_prior(manager: ManagerDep) -> dict:
    """The prior new segmentation sessions use (null until one is learned)."""
    return {"prior": manager.visual_prior}


@router.post("/api/visual-prior/learn", response_model=VisualPriorState, dependencies=[Operator])
async def learn_visual_prior(manager: ManagerDep, body: LearnPriorIn | None = None) -> dict:
    """Learn the clue (sigma and v; with {"clue": "shape"} the per-object shape clue) by
    maximum marginal likelihood from every segmentation session with at least two labelled
    parts; with {"weigh": true} also the weight of the clue, the one whose posterior pair
    probabilities score best on the labelled sessions that have pushes. Sessions made from now
    on use it. 409 when none has labels (or, to weigh, none has pushes)."""
    clue = body.clue if body is not None else "compact"
    weigh = body.weigh if body is not None else False
    return {"prior": await manager.learn_visual_prior(clue, weigh)}
