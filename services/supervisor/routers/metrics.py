"""Prometheus text exposition: requests, acks, e-stops, the latest controller/robot figures."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse

from services.supervisor.deps import READ, SupervisorDep, json_errors
from services.supervisor.metrics import CONTENT_TYPE

router = APIRouter(tags=["metrics"], dependencies=READ)


@router.get(
    "/metrics",
    response_class=PlainTextResponse,
    responses={
        200: {
            "content": {CONTENT_TYPE: {"schema": {"type": "string"}}},
            "description": "Prometheus text.",
        },
        **json_errors(401, 403, 422),
    },
)
def metrics(supervisor: SupervisorDep) -> PlainTextResponse:
    """Prometheus text format (prometheus_client's exposition)."""
    return PlainTextResponse(supervisor.metrics.exposition(), media_type=CONTENT_TYPE)
