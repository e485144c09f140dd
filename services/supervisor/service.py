"""Run the supervisor: uvicorn serving the app until ``stop`` is set or a signal arrives."""

from __future__ import annotations

import logging
import threading

from services.supervisor.settings import SupervisorSettings

log = logging.getLogger("bioimp.supervisor")


def main(settings: SupervisorSettings, stop: threading.Event) -> int:
    import uvicorn

    from services.supervisor.app import create_app, wrap
    from services.supervisor.security import load_tokens

    try:
        tokens = load_tokens(settings)
    except (OSError, ValueError) as exc:
        log.error("cannot load write tokens: %s", exc)
        return 2
    if tokens.generated_at is not None:
        print(
            f"generated a write token for '{tokens.holders()[0].name}' in {tokens.generated_at} "
            "(mode 0600); send it as `Authorization: Bearer <token>`",
            flush=True,
        )
    app = create_app(settings, tokens)
    config = uvicorn.Config(
        wrap(app, settings),
        host=settings.host,
        port=settings.port,
        log_level="warning" if settings.log_level == "info" else settings.log_level,
        timeout_graceful_shutdown=1,
        ws_max_size=64 * 1024,
        lifespan="on",
    )
    server = uvicorn.Server(config)

    def watch() -> None:
        # Announce only once the socket is bound, and turn ``stop`` into a server exit.
        while not stop.wait(0.05):
            if server.started:
                print(f"supervisor ready on http://{settings.host}:{settings.port}", flush=True)
                break
            if server.should_exit:
                return
        stop.wait()
        server.should_exit = True

    threading.Thread(target=watch, name="supervisor-stop", daemon=True).start()
    server.run()
    stop.set()
    return 0 if server.started else 1
