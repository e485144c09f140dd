"""Latest telemetry, and a WebSocket stream of it decimated to at most 50 Hz.

The stream never touches the control loop: Zenoh callbacks only overwrite the newest payload
(fleet.RawLatest) and each WebSocket has its own task that wakes at the stream rate, sends
the newest frame if a new one arrived, and waits for a slow client without queueing frames.
"""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Query, WebSocket, WebSocketDisconnect

from schemas.messages import ApiErrorCode
from services.supervisor.core import Supervisor
from services.supervisor.deps import READ, READ_ERRORS, Link, RobotId, errors
from services.supervisor.fleet import RobotLink
from services.supervisor.models import ApiError, Telemetry
from services.supervisor.security import TokenSet, is_loopback

router = APIRouter(prefix="/robots/{robot}", tags=["telemetry"])
POLICY_VIOLATION = 1008
MAX_CLOSE_REASON_BYTES = 123  # RFC 6455: a close frame's payload is at most 125 bytes


async def refuse(websocket: WebSocket, error: ApiErrorCode, detail: str) -> None:
    """Accept, then close with 1008 and ``{"error", "detail"}`` (ApiError's codes) as the
    reason: refused before the handshake, a client would only see a bare HTTP 403."""
    reason = ApiError(error=error, detail=detail).model_dump_json(include={"error", "detail"})
    while len(reason.encode()) > MAX_CLOSE_REASON_BYTES:
        detail = detail[:-8]
        reason = ApiError(error=error, detail=detail + "...").model_dump_json(
            include={"error", "detail"}
        )
    await websocket.accept()
    await websocket.close(code=POLICY_VIOLATION, reason=reason)


def latest(link: RobotLink) -> Telemetry:
    return Telemetry(
        robot=link.robot,
        joint_state=link.joint_state.value(),
        adaptation=link.adaptation.value(),
    )


@router.get(
    "/telemetry",
    response_model=Telemetry,
    dependencies=READ,
    responses={**READ_ERRORS, **errors(404)},
)
def get_telemetry(link: Link) -> Telemetry:
    """The newest JointState and AdaptationState received (null until one arrives)."""
    return latest(link)


@router.websocket("/telemetry/stream")
async def stream_telemetry(
    websocket: WebSocket,
    robot: RobotId,
    max_hz: Annotated[float, Query(gt=0, le=50)] = 50.0,
    token: Annotated[str | None, Query(description="Needed when reads need a token.")] = None,
) -> None:
    """Frames shaped like `GET .../telemetry`, at most ``max_hz`` per second, only when new
    data arrived."""
    supervisor: Supervisor = websocket.app.state.supervisor
    tokens: TokenSet = websocket.app.state.tokens
    client = websocket.client.host if websocket.client else None
    needs_token = supervisor.settings.require_read_token or not is_loopback(client)
    if needs_token and not token:
        await refuse(websocket, "unauthorized", "this needs ?token=<token>")
        return
    if needs_token and tokens.identify(token or "") is None:
        await refuse(websocket, "forbidden", "the token is not valid for this supervisor")
        return
    link = supervisor.fleet.link(robot)
    if link is None:
        await refuse(websocket, "not_found", f"no service of robot {robot!r} has been seen")
        return
    await websocket.accept()
    period = 1.0 / min(max_hz, supervisor.settings.stream_max_hz)
    supervisor.metrics.stream_clients.inc()
    sender = asyncio.create_task(_send(websocket, link, period, supervisor))
    try:
        while True:
            await websocket.receive_text()  # only to notice the client leaving
    except WebSocketDisconnect:
        pass
    finally:
        sender.cancel()
        supervisor.metrics.stream_clients.dec()


async def _send(websocket: WebSocket, link: RobotLink, period: float, sup: Supervisor) -> None:
    last = (-1, -1)
    try:
        while True:
            await asyncio.sleep(period)
            counts = (link.joint_state.received, link.adaptation.received)
            if counts == last:
                continue
            last = counts
            await websocket.send_text(latest(link).model_dump_json())
            sup.metrics.frames_sent.inc()
    except (WebSocketDisconnect, RuntimeError):
        pass  # the client left while we were sending
