"""The console's web side: the page, the login, and the one WebSocket per browser.

Routes: `/` the page (static/, plain JS and a canvas: no build step, nothing
fetched from elsewhere), `/login` (GET the form, POST `{"user", "password"}`),
`/logout` (POST), `/ws` the WebSocket. The page never gets a session it did
not log in for, and the WebSocket accepts only a session cookie and a page of
this origin (a page elsewhere cannot ride a cookie into it): it is closed with
4403 for another site's page and 4401 with no live session, after the
handshake, so the page can read why (a refused handshake is a bare 1006).

A POST must come from this origin (or name none), say `application/json` (a
form posts without a preflight from any site: 415) and carry at most
MAX_BODY bytes (413); a login that failed too often is answered 429 with
Retry-After (auth.py). Sessions end (auth.py: logout, a rotated password, a
removed user, a changed role, expiry): every SWEEP_PERIOD the app asks which
did and closes their sockets with 4401 and the reason, and each request on a
socket checks its session first.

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
import math
from collections.abc import AsyncIterator, Mapping
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from starlette.applications import Starlette
from starlette.requests import Request as HttpRequest
from starlette.responses import FileResponse, JSONResponse, RedirectResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect, WebSocketState

from services.console.actions import ActionError, Actions, Desk
from services.console.auth import COOKIE, LoginError, Logins, Session, Throttled
from services.console.bridge import Bridge
from services.console.outbox import Outbox
from services.console.views import PANELS
from telesocial.errors import TelesocialError

log = logging.getLogger(__name__)

STATIC = Path(__file__).parent / "static"
#: Requests of one browser running at once (each a query); more are refused as busy.
MAX_PENDING = 8
#: How often the open sockets' sessions are checked (a removed user's socket closes
#: within about this).
SWEEP_PERIOD = 0.25
#: The largest POST body: a login is a name and a password.
MAX_BODY = 4096
#: Close codes: no live session (log in; the reason says why it ended), another site.
CLOSE_LOGIN = 4401
CLOSE_ORIGIN = 4403


class Refused(TelesocialError):
    """An HTTP request refused before it is looked at: its status and why."""

    def __init__(self, status: int, error: str) -> None:
        super().__init__(error)
        self.status = status

    def response(self) -> Response:
        return JSONResponse({"error": str(self)}, status_code=self.status)


def same_origin(headers: Mapping[str, str]) -> bool:
    """No Origin (not a browser's cross-site request) or this very host's."""
    origin = headers.get("origin")
    return origin is None or urlsplit(origin).netloc == headers.get("host")


async def json_body(request: HttpRequest) -> bytes:
    """The body of a state-changing POST, or Refused: another site's page (403), not
    JSON (415: a form needs no CORS preflight, so any site's page can post one), more
    than MAX_BODY bytes (413, counted as they come: a chunked body has no length)."""
    if not same_origin(request.headers):
        raise Refused(403, "another site's page")
    media = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media != "application/json":
        raise Refused(415, "send JSON (Content-Type: application/json)")
    length = request.headers.get("content-length", "0")
    if not length.isdigit() or int(length) > MAX_BODY:
        raise Refused(413, f"a body of at most {MAX_BODY} bytes")
    body = bytearray()
    async for chunk in request.stream():
        body += chunk
        if len(body) > MAX_BODY:
            raise Refused(413, f"a body of at most {MAX_BODY} bytes")
    return bytes(body)


class Console:
    """The app's state: who is logged in, the bridge, the actions, the open sockets."""

    def __init__(self, bridge: Bridge, actions: Actions, logins: Logins, tls: bool) -> None:
        self.bridge = bridge
        self.actions = actions
        self.logins = logins
        self.tls = tls
        #: Session token -> its open sockets; touched on the event loop only.
        self._sockets: dict[str, set[WebSocket]] = {}
        self._watcher: asyncio.Task[None] | None = None
        self.counters = {"cross_site": 0, "not_json": 0, "too_large": 0, "bad_body": 0}

    def session_of(self, cookies: Mapping[str, str]) -> Session | None:
        session = self.logins.session(cookies.get(COOKIE))
        if session is None and self.logins.open:
            session = self.logins.login(None, None)
        return session

    def _alive(self, session: Session) -> bool:
        return self.logins.open or self.logins.session(session.token) is not None

    # -- sessions that end -----------------------------------------------

    @contextlib.asynccontextmanager
    async def lifespan(self, _app: Starlette) -> AsyncIterator[None]:
        self._watch_sessions()
        try:
            yield
        finally:
            if self._watcher is not None:
                self._watcher.cancel()

    def _watch_sessions(self) -> None:
        """The sweeper, started once (by the lifespan, or the first socket where the
        server runs none)."""
        if self._watcher is None or self._watcher.done():
            self._watcher = asyncio.get_running_loop().create_task(self._sweep_forever())

    async def _sweep_forever(self) -> None:
        while True:
            await asyncio.sleep(SWEEP_PERIOD)
            try:
                await self.end_sessions()
            except Exception:  # a bug here must not leave ended sessions open for good
                log.exception("console: the session sweep failed")

    async def end_sessions(self) -> None:
        """Close the sockets of every session that ended, with 4401 and why."""
        for ended in self.logins.sweep():
            sockets = self._sockets.pop(ended.token, set())
            log.info("console: %s's session ended (%s)", ended.user, ended.reason)
            for ws in sockets:
                await _close(ws, CLOSE_LOGIN, ended.reason)

    # -- HTTP ------------------------------------------------------------

    async def index(self, request: HttpRequest) -> Response:
        if self.logins.session(request.cookies.get(COOKIE)) is None and not self.logins.open:
            return RedirectResponse("/login", status_code=303)
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

    async def no_icon(self, _request: HttpRequest) -> Response:
        return Response(status_code=204)  # browsers ask; there is none

    async def login_page(self, _request: HttpRequest) -> Response:
        return FileResponse(STATIC / "login.html")

    async def _body(self, request: HttpRequest) -> bytes:
        """json_body, its refusals counted."""
        try:
            return await json_body(request)
        except Refused as exc:
            kind = {403: "cross_site", 415: "not_json", 413: "too_large"}[exc.status]
            self.counters[kind] += 1
            raise

    async def login(self, request: HttpRequest) -> Response:
        try:
            name, password = _credentials(await self._body(request))
            address = request.client.host if request.client else None
            session = self.logins.login(name, password, address)
        except Refused as exc:
            if exc.status == 400:
                self.counters["bad_body"] += 1
            return exc.response()
        except Throttled as exc:
            return _too_many(exc)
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
        try:
            await self._body(request)  # the same guards: a logout changes state too
        except Refused as exc:
            return exc.response()
        self.logins.logout(request.cookies.get(COOKIE))
        await self.end_sessions()  # its sockets close now, not at the next sweep
        response = JSONResponse({"ok": True})
        response.delete_cookie(COOKIE)
        return response

    # -- WebSocket -------------------------------------------------------

    async def socket(self, ws: WebSocket) -> None:
        self._watch_sessions()
        if not same_origin(ws.headers):
            self.counters["cross_site"] += 1
            await _refuse(ws, CLOSE_ORIGIN, "another site's page")
            return
        session = self.session_of(ws.cookies)
        if session is None:
            await _refuse(ws, CLOSE_LOGIN, "log in first")
            return
        await ws.accept()
        self._sockets.setdefault(session.token, set()).add(ws)
        try:
            await self._serve(ws, session)
        finally:
            sockets = self._sockets.get(session.token)
            if sockets is not None:
                sockets.discard(ws)
                if not sockets:
                    del self._sockets[session.token]

    async def _serve(self, ws: WebSocket, session: Session) -> None:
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
            # Until the browser goes or end_sessions closes this socket.
            while ws.application_state == WebSocketState.CONNECTED:
                text = await ws.receive_text()
                if not self._alive(session):
                    await self.end_sessions()  # ended since the last sweep: not acted on
                    break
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


def _credentials(body: bytes) -> tuple[object, object]:
    """The user and password a login's body names; Refused (400) if it is no JSON object."""
    try:
        data = json.loads(body)
    except ValueError as exc:  # UnicodeDecodeError too
        raise Refused(400, f"the body is not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise Refused(400, 'send {"user": ..., "password": ...}')
    return data.get("user"), data.get("password")


def _too_many(exc: Throttled) -> Response:
    retry = str(math.ceil(exc.retry_after))
    return JSONResponse({"error": str(exc)}, status_code=429, headers={"Retry-After": retry})


async def _refuse(ws: WebSocket, code: int, reason: str) -> None:
    """Accept, then close with why: a page reads a close code, not a refused handshake."""
    await ws.accept()
    await _close(ws, code, reason)


async def _close(ws: WebSocket, code: int, reason: str) -> None:
    # The browser may be gone already, or the socket closing on its own.
    with contextlib.suppress(RuntimeError, WebSocketDisconnect, OSError):
        await ws.close(code=code, reason=reason)


def _id_of(text: str) -> int | None:
    """The id of a request that failed its checks, if it had a readable one."""
    try:
        rid = json.loads(text).get("id")
    except (ValueError, AttributeError):
        return None
    return rid if isinstance(rid, int) and not isinstance(rid, bool) else None


def make_app(console: Console) -> Starlette:
    return Starlette(
        lifespan=console.lifespan,
        routes=[
            Route("/", console.index),
            Route("/login", console.login_page, methods=["GET"]),
            Route("/login", console.login, methods=["POST"]),
            Route("/logout", console.logout, methods=["POST"]),
            Route("/favicon.ico", console.no_icon),
            WebSocketRoute("/ws", console.socket),
            Mount("/static", StaticFiles(directory=STATIC), name="static"),
        ],
    )
