"""Read rounds over HTTP, for readers without Zenoh: the same decoder, checks and counters."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request, status
from fastapi.concurrency import run_in_threadpool

from rfidloc import wire
from rfidloc.api_models import Problem, ReadsAccepted, RoundDrop
from rfidloc.service.api.deps import EngineDep, SiteDep, State, Writer

router = APIRouter(prefix="/sites/{site}", tags=["reads"])

_BODY_SCHEMA = {
    "oneOf": [
        {"$ref": "#/components/schemas/ReadRound"},
        {"type": "array", "items": {"$ref": "#/components/schemas/ReadRound"}, "minItems": 1},
    ]
}


@router.post(
    "/reads",
    status_code=202,
    response_model=ReadsAccepted,
    responses={
        401: {"model": Problem},
        404: {"model": Problem},
        413: {"model": Problem},
        422: {"model": Problem},
    },
    dependencies=[Writer],
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": _BODY_SCHEMA}},
        }
    },
)
async def post_reads(request: Request, runtime: SiteDep, engine: EngineDep, state: State) -> Any:
    """One read round or a batch (array): a batch is one UHF sweep (docs/wire-contract.md).

    A round of a reader the site does not have, or out of time order, answers 422 with
    the drop's reason (the site decides what is known, so the schema cannot)."""
    body = await request.body()
    engine.metrics.payloads_in.labels(channel="reads", transport="http").inc()
    try:
        rounds = wire.decode_reads(body, max_bytes=state.settings.max_payload_bytes)
    except wire.WireError as exc:
        engine.metrics.dropped.labels(channel="reads", reason=exc.reason.value).inc()
        code = (
            status.HTTP_413_CONTENT_TOO_LARGE
            if exc.reason == wire.DropReason.OVERSIZED
            else status.HTTP_422_UNPROCESSABLE_CONTENT
        )
        raise HTTPException(code, {"reason": exc.reason.value, "detail": exc.detail}) from None
    drops = await run_in_threadpool(
        engine.accept_rounds, runtime, rounds, batch=wire.is_batch(body)
    )
    dropped = [RoundDrop(index=i, reason=d.reason, detail=d.detail) for i, d in drops]
    if drops and len(drops) == len(rounds):
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_CONTENT,
            {
                "reason": drops[0][1].reason.value,
                "detail": drops[0][1].detail,
                "dropped": len(drops),
            },
        )
    return ReadsAccepted(accepted=len(rounds) - len(drops), dropped=dropped)
