"""Scenes: the built-in ones, the `--scene FILE` one, and scene files uploaded by operators."""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, Body

from server.deps import ManagerDep, Operator
from server.schemas import SceneOut
from server.sessions import Refused
from server.sessions.audit import ACTOR

router = APIRouter(prefix="/api/scenes", tags=["scenes"])


async def _upload(manager: Any, kind: str, record: dict[str, Any]) -> dict:
    try:
        json.dumps(record, allow_nan=False)
    except ValueError:
        raise Refused(422, f"the {kind.replace('-', ' ')} holds NaN or infinity") from None
    out = await manager.add_upload(kind, record)
    out["uploaded_by"] = ACTOR.get()
    return out


@router.get("", response_model=list[SceneOut])
async def list_scenes(manager: ManagerDep) -> list[dict]:
    """Every scene a segmentation session can be made on (`POST /api/sessions {"scene"}`)."""
    return manager.list_scenes()


@router.post("", status_code=201, response_model=SceneOut, dependencies=[Operator])
async def upload_scene(
    manager: ManagerDep,
    scene: Annotated[dict[str, Any], Body(description="a scene file, nudge.scene/1")],
) -> dict:
    """Keep a scene file under its `name` for new sessions. It is checked in full now (the
    objects, the model files in pybullet_data or on the server, overlaps, reach): a bad file
    is 422 with the field at fault, a name taken 409, and nothing is kept."""
    return await _upload(manager, "scene", scene)


sets_router = APIRouter(prefix="/api/object-sets", tags=["scenes"])


@sets_router.get("", response_model=list[SceneOut])
async def list_object_sets(manager: ManagerDep) -> list[dict]:
    """Every object set a recognition session can be made on (`POST /api/sessions
    {"kind": "recognition", "objects": NAME}`, or `"scene": "NAME[:object]"`)."""
    return manager.list_object_sets()


@sets_router.post("", status_code=201, response_model=SceneOut, dependencies=[Operator])
async def upload_object_set(
    manager: ManagerDep,
    objects: Annotated[dict[str, Any], Body(description="an object set, nudge.object-set/1")],
) -> dict:
    """Keep an object set under its `name` for new recognition sessions, checked in full now
    (fields, model files, names): 422 with the field at fault, 409 for a name taken. Its
    library is taught when the first session on it starts (minutes; the session shows
    "starting"), then cached by the set's content hash."""
    return await _upload(manager, "object-set", objects)
