"""The 3D views (viser) through the dashboard's own port.

Viser's server has no authentication of its own, so ``cm4rasse serve`` binds it (and the
replay's) to loopback only and relays it here: ``GET /viser/NAME/`` serves viser's client page
and ``/viser/NAME`` (the URL that page opens by default: its own address, slash dropped) is a
websocket relayed message for message to the viser server on loopback. A browser on another
machine therefore reaches a 3D view only through this relay, and so through the app's
:mod:`server.guard`: its Host and Origin checks, and its token when the server has one (the
session cookie that the page's websocket carries, or ``?token=`` on the websocket itself).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from pathlib import Path

import anyio
import viser
import websockets
from fastapi import APIRouter, HTTPException, WebSocket
from fastapi.responses import HTMLResponse
from starlette.websockets import WebSocketDisconnect

from server.api_models import ErrorMessage

#: viser's stock client, one self-contained HTML file in the installed package.
CLIENT_PAGE = Path(viser.__file__).parent / "client" / "build" / "index.html"
PAGE_HTML = CLIENT_PAGE.read_bytes()
MAX_MESSAGE = 50 * 1024 * 1024  # bytes: viser's own limit on its websocket
#: websocket close code (RFC 6455): try again later.
WS_TRY_AGAIN = 1013
#: Close codes a close frame must not carry (RFC 6455 §7.4.1); "going away" stands in.
UNSENDABLE = (None, 1005, 1006, 1015)
#: what either side raises once the other has gone: the relay then ends.
CLOSED = (websockets.ConnectionClosed, WebSocketDisconnect, RuntimeError, OSError)


def viser_routes(upstreams: dict[str, Callable[[], int | None]]) -> APIRouter:
    """Page and relay for each ``name → port()`` (``None``: nothing served there now)."""
    router = APIRouter(tags=["3d views"])
    for name, port in upstreams.items():
        _add_view(router, name, port)
    return router


def _add_view(router: APIRouter, name: str, port: Callable[[], int | None]) -> None:
    def page() -> HTMLResponse:
        if port() is None:
            raise HTTPException(404, f"no {name} 3D view is open")
        return HTMLResponse(PAGE_HTML)

    for path in (f"/viser/{name}/", f"/viser/{name}"):  # the websocket's URL is the page's too
        router.get(
            path,
            summary=f"the {name} 3D view (viser's page)",
            include_in_schema=path[-1] == "/",
            responses={
                200: {"content": {"text/html": {"schema": {"type": "string"}}}},
                404: {"model": ErrorMessage},
            },
        )(page)

    @router.websocket(f"/viser/{name}")
    async def relay(ws: WebSocket) -> None:
        upstream = port()
        if upstream is None:
            await ws.close(WS_TRY_AGAIN, f"no {name} 3D view is open")
            return
        await _relay(ws, upstream)


async def _relay(ws: WebSocket, port: int) -> None:
    """Relay every message both ways until either side closes; then close the other side with
    the closing side's code (viser's 1002 "version mismatch" reaches the browser)."""
    protocols = ws.scope.get("subprotocols") or None
    try:
        upstream = await websockets.connect(
            f"ws://127.0.0.1:{port}",
            subprotocols=protocols,
            max_size=MAX_MESSAGE,
            compression=None,
            open_timeout=10,
        )
    except (OSError, websockets.WebSocketException, TimeoutError):
        await ws.close(WS_TRY_AGAIN, "the 3D view is not answering")
        return
    async with upstream:
        await ws.accept(subprotocol=upstream.subprotocol)
        async with anyio.create_task_group() as both:

            async def down() -> None:
                with contextlib.suppress(*CLOSED):
                    async for message in upstream:
                        if isinstance(message, bytes):
                            await ws.send_bytes(message)
                        else:
                            await ws.send_text(message)
                both.cancel_scope.cancel()

            async def up() -> None:
                with contextlib.suppress(*CLOSED):
                    while (message := await ws.receive())["type"] != "websocket.disconnect":
                        if message.get("bytes") is not None:
                            await upstream.send(message["bytes"])
                        else:
                            await upstream.send(message.get("text") or "")
                both.cancel_scope.cancel()

            both.start_soon(down)
            both.start_soon(up)
    code = upstream.close_code
    code, reason = (code, upstream.close_reason) if code not in UNSENDABLE else (1001, "")
    with contextlib.suppress(*CLOSED):  # the browser may be gone already
        await ws.close(code, reason or "")
