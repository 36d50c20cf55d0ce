"""The WebSocket front of the Foxglove viewer: the gate at the door, then a splice.

foxglove-sdk's server has no hook on the HTTP upgrade (no Origin, header or
token check), so it listens on a private loopback port and this front, on the
public address, answers the upgrade: a request the gate refuses gets HTTP 403
and is counted; one it lets in is opened to the SDK server with the same
subprotocols (so the SDK still negotiates the Foxglove protocol version) and
the frames are copied both ways unchanged. The public TLS ends here; the link
to the SDK is TLS of its own (inner.py).

It runs its own asyncio loop on a thread: the service's main thread is the
Node's (node.run()), as in every service.
"""

from __future__ import annotations

import asyncio
import http
import logging
import ssl
import threading
from collections.abc import Callable
from contextlib import suppress

from websockets.asyncio.client import ClientConnection, connect
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed, InvalidHandshake, InvalidHeader, InvalidStatus
from websockets.headers import parse_subprotocol
from websockets.http11 import Request, Response
from websockets.typing import Subprotocol

from services.foxglove.gate import Gate

log = logging.getLogger(__name__)

#: Frames from a client are subscriptions and the like; the SDK takes no client data here.
CLIENT_MAX_FRAME = 1 << 20
UPSTREAM_OPEN_TIMEOUT = 5.0
UPSTREAM_FAILED = "upstream_failed"
BAD_REQUEST = "refused_bad_request"
CLIENTS = "clients_accepted"

Count = Callable[[str], object]


def offered_subprotocols(headers: Headers) -> list[Subprotocol]:
    return [
        p for value in headers.get_all("Sec-WebSocket-Protocol") for p in parse_subprotocol(value)
    ]


class Front:
    """`start()` binds the public address; `stop()` closes it and every connection."""

    def __init__(
        self,
        gate: Gate,
        upstream_port: int,
        count: Count,
        tls: ssl.SSLContext | None = None,
        upstream_tls: ssl.SSLContext | None = None,
    ) -> None:
        self.gate = gate
        scheme = "wss" if upstream_tls else "ws"
        self.upstream = f"{scheme}://127.0.0.1:{upstream_port}/"  # no query: the token stays
        self.upstream_tls = upstream_tls
        self.count = count
        self.tls = tls
        self.port = 0
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="foxglove-front")
        self._server: Server | None = None
        self._opened: dict[ServerConnection, ClientConnection] = {}
        self._tasks: set[asyncio.Task[None]] = set()

    def start(self, host: str, port: int) -> int:
        """Listen on host:port (0: any free port); the port. OSError if it cannot bind."""
        self._thread.start()
        future = asyncio.run_coroutine_threadsafe(self._serve(host, port), self._loop)
        try:
            self._server = future.result(timeout=10)
        except BaseException:
            self._stop_loop()
            raise
        self.port = self._server.sockets[0].getsockname()[1]
        return self.port

    def stop(self) -> None:
        """Idempotent; also after a failed `start()`."""
        if self._server is not None and not self._loop.is_closed():
            future = asyncio.run_coroutine_threadsafe(self._close(), self._loop)
            with suppress(Exception):
                future.result(timeout=5)
        self._stop_loop()

    def _stop_loop(self) -> None:
        if self._loop.is_closed() or not self._thread.is_alive():
            return  # stopped already, or never started
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5)
        if not self._thread.is_alive():
            self._loop.close()

    async def _serve(self, host: str, port: int) -> Server:
        return await serve(
            self._relay,
            host,
            port,
            ssl=self.tls,
            process_request=self._admit,
            select_subprotocol=self._same_subprotocol,
            compression=None,  # the robot's CPU is for the robot; the SDK frames are binary
            max_size=CLIENT_MAX_FRAME,
        )

    async def _close(self) -> None:
        assert self._server is not None
        self._server.close(close_connections=True)
        await self._server.wait_closed()
        for upstream in list(self._opened.values()):
            await upstream.close()

    async def _admit(self, client: ServerConnection, request: Request) -> Response | None:
        """403 for what the gate refuses; else the SDK side opened, or why not."""
        peer = str(client.remote_address[0]) if client.remote_address else ""
        reason = self.gate.refusal(
            request.headers.get_all("Origin"),
            request.path,
            request.headers.get("Authorization"),
            peer,
        )
        if reason is not None:
            self.count(reason)
            # Never the request's path: it may carry a token, right or wrong.
            origin = request.headers.get("Origin", "none")
            log.warning("foxglove: %s: a client at %s, Origin %s", reason, peer, origin)
            return client.respond(http.HTTPStatus.FORBIDDEN, f"forbidden: {reason}\n")
        return await self._open_upstream(client, request)

    async def _open_upstream(self, client: ServerConnection, request: Request) -> Response | None:
        try:
            offered = offered_subprotocols(request.headers)
        except InvalidHeader as exc:
            self.count(BAD_REQUEST)
            return client.respond(http.HTTPStatus.BAD_REQUEST, f"{exc}\n")
        try:
            upstream = await connect(
                self.upstream,
                ssl=self.upstream_tls,
                subprotocols=offered or None,
                compression=None,
                max_size=None,  # the SDK's frames (scans, scenes) are the SDK's business
                open_timeout=UPSTREAM_OPEN_TIMEOUT,
                ping_interval=None,  # loopback: no dead peer to detect
            )
        except InvalidStatus as exc:
            # The SDK's own answer (e.g. no Foxglove subprotocol offered), passed on.
            return client.respond(exc.response.status_code, "the Foxglove server refused\n")
        except (OSError, TimeoutError, InvalidHandshake) as exc:
            self.count(UPSTREAM_FAILED)
            log.error("foxglove: the SDK server did not open: %s", exc)
            return client.respond(http.HTTPStatus.BAD_GATEWAY, "the Foxglove server is down\n")
        self._opened[client] = upstream
        self._spawn(self._close_with(client, upstream))
        return None

    def _same_subprotocol(
        self, client: ServerConnection, offered: list[Subprotocol]
    ) -> Subprotocol | None:
        """What the SDK chose among the client's offers, so both sides speak the same."""
        upstream = self._opened.get(client)
        return upstream.subprotocol if upstream is not None else None

    async def _relay(self, client: ServerConnection) -> None:
        upstream = self._opened.get(client)
        if upstream is None:
            return
        self.count(CLIENTS)
        copies = [
            asyncio.create_task(copy_frames(client, upstream)),
            asyncio.create_task(copy_frames(upstream, client)),
        ]
        _, pending = await asyncio.wait(copies, return_when=asyncio.FIRST_COMPLETED)
        for task in pending:
            task.cancel()
        await asyncio.gather(*pending, return_exceptions=True)
        await upstream.close()

    async def _close_with(self, client: ServerConnection, upstream: ClientConnection) -> None:
        """The SDK side goes when the client does, whether or not its handshake finished."""
        try:
            await client.wait_closed()
        finally:
            self._opened.pop(client, None)
            await upstream.close()

    def _spawn(self, coroutine: object) -> None:
        task = asyncio.ensure_future(coroutine)  # type: ignore[arg-type]
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)


async def copy_frames(
    source: ServerConnection | ClientConnection, sink: ServerConnection | ClientConnection
) -> None:
    """Every frame, text as text and binary as binary, until either side closes."""
    with suppress(ConnectionClosed):
        async for frame in source:
            await sink.send(frame)
