"""The FastAPI application: one Zenoh session opened in the lifespan, /api/v1 routers, the
dashboard at /, and a guard that refuses oversized bodies and counts requests."""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request, WebSocket
from fastapi.exceptions import RequestValidationError, WebSocketRequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from bioimp.runtime.bus import Node
from schemas.status import SupervisorStatus
from services.supervisor.core import Supervisor
from services.supervisor.errors import Problem, field_errors
from services.supervisor.metrics import Metrics
from services.supervisor.models import ApiError, FieldError
from services.supervisor.routers import (
    audit,
    description,
    estop,
    gains,
    health,
    limits,
    metrics,
    presets,
    robots,
    telemetry,
    tokens,
)
from services.supervisor.security import TokenSet
from services.supervisor.settings import SupervisorSettings
from services.supervisor.store import Store

log = logging.getLogger("bioimp.supervisor")
API = "/api/v1"
STATIC = Path(__file__).parent / "static"
STATUS_PERIOD_S = 1.0
DESCRIPTION = """\
Change a running bioimp robot's gains and safety limits, engage and reset its e-stop, and
watch it adapt. Every write needs `Authorization: Bearer <token>` of a role that may make it
(viewer: reads; operator: gains, limits, presets, e-stop; admin: also tokens) and is answered
only after the processes that enforce it acknowledged it; every write is in the audit log,
under the token holder's name.
Errors always have the `ApiError` shape. See docs/api.md.
"""


def _error_code(status: int) -> str:
    return {
        401: "unauthorized",
        403: "forbidden",
        404: "not_found",
        405: "not_allowed",
        413: "too_large",
    }.get(status, "internal" if status >= 500 else "validation")


def _error(status: int, body: ApiError, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse(body.model_dump(mode="json"), status_code=status, headers=headers)


class Guard:
    """Outermost ASGI layer: refuse bodies over the limit (413) and count every request.

    Bodies are small (a full Gains is ~1 KB), so the guard reads the body itself, up to the
    limit, and hands it on whole; a chunked upload cannot slip past the limit.
    """

    def __init__(self, app: ASGIApp, max_body: int, metrics: Metrics) -> None:
        self.app = app
        self.max_body = max_body
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status = 500

        async def counting_send(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        try:
            body = await self._read_body(scope, receive)
            if body is None:
                status = 413
                await self._too_large(send)
                return
            delivered = False

            async def replay() -> Message:
                nonlocal delivered
                if delivered:
                    return await receive()  # waits for http.disconnect
                delivered = True
                return {"type": "http.request", "body": body, "more_body": False}

            await self.app(scope, replay, counting_send)
        finally:
            route_path = getattr(scope.get("route"), "path", None)
            if route_path is None:
                path = "unmatched"
            elif scope["path"].startswith(API) and not route_path.startswith(API):
                path = API + route_path  # routes of included routers carry no prefix
            else:
                path = route_path
            self.metrics.request(scope["method"], path, status)

    async def _read_body(self, scope: Scope, receive: Receive) -> bytes | None:
        length = dict(scope["headers"]).get(b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_body):
            return None
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":
                break
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_body:
                return None
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        return b"".join(chunks)

    async def _too_large(self, send: Send) -> None:
        body = ApiError(error="too_large", detail=f"request body over {self.max_body} bytes")
        payload = json.dumps(body.model_dump(mode="json")).encode()
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(payload)).encode()),
                    (b"connection", b"close"),
                ],
            }
        )
        await send({"type": "http.response.body", "body": payload})


async def _status_loop(supervisor: Supervisor) -> None:
    """1 Hz: publish our status per robot and look for revisions that drifted."""
    while True:
        await asyncio.sleep(STATUS_PERIOD_S)
        try:
            supervisor.reconciler.check_revisions()
            supervisor.reconciler.check_tanks()
            requests = supervisor.metrics.requests_served()
            audit_entries = supervisor.store.audit_count()
            for robot, link in list(supervisor.fleet.links.items()):
                gains = supervisor.store.latest_gains(robot)
                lims = supervisor.store.latest_limits(robot)
                pub = link.status_publisher
                pub.put(
                    SupervisorStatus(
                        seq=pub.next_seq(),
                        stamp_ns=time.time_ns(),
                        url=supervisor.url,
                        requests=requests,
                        gains_revision=None if gains is None else gains.revision,
                        limits_revision=None if lims is None else lims.revision,
                        estop_engaged=link.latch().engaged,
                        stream_clients=supervisor.metrics.open_streams(),
                        audit_entries=audit_entries,
                        rejected=supervisor.rejects.snapshot(),
                    )
                )
        except Exception:
            log.exception("status tick failed")


def create_app(settings: SupervisorSettings, token_set: TokenSet) -> FastAPI:
    app_metrics = Metrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        store = Store(settings.state_dir)
        node = await asyncio.to_thread(Node.open, settings)
        try:
            with node:
                loop = asyncio.get_running_loop()
                supervisor = Supervisor(settings, node, store, app_metrics, loop)
                app.state.supervisor = supervisor
                ticker = loop.create_task(_status_loop(supervisor))
                node.own("status ticker", ticker.cancel)
                yield
        finally:
            store.close()

    app = FastAPI(
        title="bioimp supervisor",
        version="1",
        description=DESCRIPTION,
        lifespan=lifespan,
        openapi_url=f"{API}/openapi.json",
        docs_url=None,  # Swagger UI would load its assets from a CDN
        redoc_url=None,
    )
    app.state.tokens = token_set

    @app.exception_handler(Problem)
    async def on_problem(_request: Request, exc: Problem) -> JSONResponse:
        return _error(exc.status, exc.body, exc.headers)

    @app.exception_handler(RequestValidationError)
    async def on_invalid(_request: Request, exc: RequestValidationError) -> JSONResponse:
        fields = field_errors(exc.errors())
        body = ApiError(error="validation", detail=f"{len(fields)} invalid field(s)", fields=fields)
        return _error(422, body)

    @app.exception_handler(WebSocketRequestValidationError)
    async def on_invalid_stream(websocket: WebSocket, exc: WebSocketRequestValidationError) -> None:
        problems = "; ".join(f"{f.field}: {f.message}" for f in field_errors(exc.errors()))
        await telemetry.refuse(websocket, "validation", problems)

    @app.exception_handler(StarletteHTTPException)
    async def on_http(_request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 400:  # an undecodable body: as invalid as malformed JSON
            field = FieldError(field="(body)", message=str(exc.detail), type="json_invalid")
            return _error(422, ApiError(error="validation", detail=str(exc.detail), fields=[field]))
        body = ApiError.model_validate(
            {"error": _error_code(exc.status_code), "detail": str(exc.detail)}
        )
        return _error(exc.status_code, body, dict(exc.headers or {}))

    @app.exception_handler(Exception)
    async def on_bug(_request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error")
        return _error(500, ApiError(error="internal", detail=type(exc).__name__))

    for router in (
        robots.router,
        robots.per_robot,
        description.router,
        gains.router,
        presets.router,
        limits.router,
        estop.router,
        estop.every_robot,
        telemetry.router,
        audit.router,
        metrics.router,
        health.router,
        tokens.router,
    ):
        app.include_router(router, prefix=API)
    # Probes and scrapers conventionally look at the root.
    app.add_api_route("/healthz", health.healthz, include_in_schema=False)
    app.add_api_route(
        "/metrics",
        metrics.metrics,
        include_in_schema=False,
        dependencies=metrics.router.dependencies,
    )

    @app.get("/", include_in_schema=False)
    def dashboard() -> FileResponse:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    app.mount("/static", StaticFiles(directory=STATIC), name="static")
    app.state.metrics = app_metrics
    return app


def wrap(app: FastAPI, settings: SupervisorSettings) -> Any:
    """The ASGI application to serve: the app behind the body-size and metrics guard."""
    return Guard(app, settings.max_body_bytes, app.state.metrics)
