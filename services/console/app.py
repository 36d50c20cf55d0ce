"""The console's web side: the page, the login, and the one WebSocket per browser.

Routes: `/` the page (static/, plain JS and a canvas: no build step, nothing
fetched from elsewhere), `/login` (GET the form, POST `{"user", "password"}`),
`/logout`, `/ws` the WebSocket. The page never gets a session it did not log
in for, and the WebSocket accepts only a session cookie and a page of this
origin (a page elsewhere cannot ride a cookie into it).

Per WebSocket: its Outbox (outbox.py) drained by a sender task at most 20
times a second, and its requests each checked (actions.py) then run —
queries on a worker thread, so a 15 s policy swap never holds up an e-stop
sent after it.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from starlette.applications import Starlette
from starlette.requests import Request as HttpRequest
from starlette.responses import FileResponse, JSONResponse, RedirectResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from services.console.actions import ActionError, Actions, Desk
from services.console.auth import COOKIE, LoginError, Logins, Session
from services.console.bridge import Bridge
from services.console.outbox import Outbox
from services.console.views import PANELS

log = logging.getLogger(__name__)

STATIC = Path(__file__).parent / "static"
#: Requests of one browser running at once (each a query); more are refused as busy.
MAX_PENDING = 8


class Console:
    """The app's state: who is logged in, the bridge, the actions."""

    def __init__(self, bridge: Bridge, actions: Actions, logins: Logins, tls: bool) -> None:
        self.bridge = bridge
        self.actions = actions
        self.logins = logins
        self.tls = tls

    def session_of(self, cookies: dict[str, str]) -> Session | None:
        session = self.logins.session(cookies.get(COOKIE))
        if session is None and self.logins.open:
            session = self.logins.login(None, None)
        return session

    # -- HTTP ------------------------------------------------------------

    async def index(self, request: HttpRequest) -> Response:
        if self.logins.session(request.cookies.get(COOKIE)) is None and not self.logins.open:
            return RedirectResponse("/login", status_code=303)
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def no_icon(self, _request: HttpRequest) -> Response:
        return Response(status_code=204)  # browsers ask; there is none

    async def login_page(self, _request: HttpRequest) -> Response:
        return FileResponse(STATIC / "login.html")

    async def login(self, request: HttpRequest) -> Response:
        try:
            body = json.loads(await request.body())
            if not isinstance(body, dict):
                raise LoginError('send {"user": ..., "password": ...}')
            session = self.logins.login(body.get("user"), body.get("password"))
        except (LoginError, ValueError) as exc:
            await asyncio.sleep(0.3)  # guessing passwords is slow
            return JSONResponse({"error": str(exc)}, status_code=401)
        response = JSONResponse({"user": session.user, "role": session.role})
        response.set_cookie(
            COOKIE,
            session.token,
            max_age=int(self.logins.ttl),
            httponly=True,
            samesite="strict",
            secure=self.tls,
        )
        return response

    async def logout(self, request: HttpRequest) -> Response:
        self.logins.logout(request.cookies.get(COOKIE))
        response = RedirectResponse("/login", status_code=303)
        response.delete_cookie(COOKIE)
        return response

    # -- WebSocket -------------------------------------------------------

    async def socket(self, ws: WebSocket) -> None:
        session = self.session_of(ws.cookies)
        origin = ws.headers.get("origin")
        if origin is not None and urlsplit(origin).netloc != ws.headers.get("host"):
            await ws.close(code=4403, reason="another site's page")
            return
        if session is None:
            await ws.close(code=4401, reason="log in first")
            return
        await ws.accept()
        loop = asyncio.get_running_loop()
        wake = asyncio.Event()
        outbox = Outbox()
        outbox.wake = lambda: loop.call_soon_threadsafe(wake.set)
        desk = Desk(session.user, session.role)
        outbox.event(
            {
                "t": "hello",
                "user": session.user,
                "role": session.role,
                "panels": list(PANELS[session.role]),
                "robot": self.bridge.node.robot,
                "login": not self.logins.open,
            }
        )
        client = self.bridge.connect(session.user, session.role, outbox)
        sender = asyncio.create_task(self._send(ws, outbox, wake))
        pending: set[asyncio.Task[None]] = set()
        try:
            while True:
                text = await ws.receive_text()
                self._take(desk, text, outbox, pending)
        except WebSocketDisconnect:
            pass
        finally:
            self.bridge.disconnect(client)
            sender.cancel()
            for task in pending:
                task.cancel()
            await asyncio.to_thread(self.actions.leave, desk)

    def _take(
        self, desk: Desk, text: str, outbox: Outbox, pending: set[asyncio.Task[None]]
    ) -> None:
        """Check one request now; run it inline (a put) or on a thread (a query)."""
        try:
            request = self.actions.parse(desk, text)
        except ActionError as exc:
            outbox.event({"t": "reply", "id": _id_of(text), "ok": False, "error": str(exc)})
            return
        if request.verb in ("teleop", "feedback"):
            outbox.event(self._run(desk, request))
            return
        if len(pending) >= MAX_PENDING:
            self.actions.count("busy")
            error = f"busy: {MAX_PENDING} requests of this browser are still running"
            outbox.event({"t": "reply", "id": request.id, "ok": False, "error": error})
            return

        async def run() -> None:
            outbox.event(await asyncio.to_thread(self._run, desk, request))

        task = asyncio.create_task(run())
        pending.add(task)
        task.add_done_callback(pending.discard)

    def _run(self, desk: Desk, request: Any) -> dict[str, Any]:
        base = {"t": "reply", "id": request.id, "do": request.verb}
        try:
            return {**base, "ok": True, "data": self.actions.run(desk, request)}
        except ActionError as exc:
            return {**base, "ok": False, "error": str(exc)}
        except Exception as exc:  # a bug must not take the browser's socket down
            log.exception("console: %s failed", request.verb)
            self.actions.count("errors")
            return {**base, "ok": False, "error": f"{type(exc).__name__}: {exc}"}

    @staticmethod
    async def _send(ws: WebSocket, outbox: Outbox, wake: asyncio.Event) -> None:
        with contextlib.suppress(WebSocketDisconnect, RuntimeError, asyncio.CancelledError):
            while True:
                await wake.wait()
                wake.clear()
                delay = outbox.delay()
                if delay > 0:
                    await asyncio.sleep(delay)
                text = outbox.take()
                if text is not None:
                    await ws.send_text(text)
                if outbox.pending():
                    wake.set()  # what came in meanwhile goes in the next slot


def _id_of(text: str) -> int | None:
    """The id of a request that failed its checks, if it had a readable one."""
    try:
        rid = json.loads(text).get("id")
    except (ValueError, AttributeError):
        return None
    return rid if isinstance(rid, int) and not isinstance(rid, bool) else None


def make_app(console: Console) -> Starlette:
    return Starlette(
        routes=[
            Route("/", console.index),
            Route("/login", console.login_page, methods=["GET"]),
            Route("/login", console.login, methods=["POST"]),
            Route("/logout", console.logout),
            Route("/favicon.ico", console.no_icon),
            WebSocketRoute("/ws", console.socket),
            Mount("/static", StaticFiles(directory=STATIC), name="static"),
        ]
    )
