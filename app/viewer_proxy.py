"""The viewers behind the app's own door: ``/viewer/<token>/`` on the Gradio server.

Each tab's viser server listens on 127.0.0.1 only. The browser reaches it through the
app's origin under an unguessable per-tab token: the page (viser's client) over HTTP and
its websocket (which the client opens at the page's own URL, ``ws://…/viewer/<token>``)
relayed message by message. A request without a live token is refused, so with
``--host 0.0.0.0`` nothing but the app's one port is reachable from outside, and one
visitor cannot open another's viewer.
"""

# no `from __future__ import annotations`: FastAPI reads the handlers' annotations at runtime
import asyncio
from typing import Callable

import httpx
import websockets
from fastapi import Request, WebSocket
from fastapi.responses import PlainTextResponse, Response
from starlette.websockets import WebSocketDisconnect

__all__ = ["add_viewer_routes", "VIEWER_PREFIX"]

VIEWER_PREFIX = "/viewer"
MAX_MESSAGE = 50 * 1024 * 1024  # viser's own limit (large splat messages)


def add_viewer_routes(app, port_of: Callable[[str], int | None]) -> None:
    """Routes on the app's FastAPI ``app``; ``port_of(token)`` is the local port of that
    token's viser server, or None for a token nobody holds."""
    refused = PlainTextResponse("no such viewer (it belongs to another page, or that page was closed)",
                                status_code=404)

    async def page(token: str, request: Request, path: str = "") -> Response:
        port = port_of(token)
        if port is None:
            return refused
        url = f"http://127.0.0.1:{port}/{path}"
        async with httpx.AsyncClient() as client:
            upstream = await client.get(url, params=request.query_params)
        headers = {k: v for k, v in upstream.headers.items()
                   if k.lower() in ("content-type", "cache-control", "etag", "last-modified")}
        return Response(upstream.content, status_code=upstream.status_code, headers=headers)

    async def page_at(token: str, path: str, request: Request) -> Response:
        return await page(token, request, path)

    async def relay(websocket: WebSocket, token: str) -> None:
        port = port_of(token)
        if port is None:
            await websocket.close(code=1008)  # policy violation: no such viewer
            return
        asked = [p.strip() for p in websocket.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
        try:
            upstream = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=asked or None,
                                                max_size=MAX_MESSAGE, compression=None, open_timeout=10)
        except (OSError, websockets.WebSocketException, asyncio.TimeoutError):
            await websocket.close(code=1011)
            return
        await websocket.accept(subprotocol=upstream.subprotocol)

        async def browser_to_viewer() -> None:
            while True:
                message = await websocket.receive()
                if message["type"] == "websocket.disconnect":
                    return
                data = message.get("bytes")
                await upstream.send(data if data is not None else message.get("text", ""))

        async def viewer_to_browser() -> None:
            async for data in upstream:
                if isinstance(data, bytes):
                    await websocket.send_bytes(data)
                else:
                    await websocket.send_text(data)

        async def quietly(pump) -> None:  # either side closing ends the relay, no traceback
            try:
                await pump()
            except (WebSocketDisconnect, websockets.WebSocketException, RuntimeError, OSError):
                pass

        tasks = [asyncio.ensure_future(quietly(browser_to_viewer)), asyncio.ensure_future(quietly(viewer_to_browser))]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await upstream.close()
            try:
                await websocket.close()
            except (RuntimeError, WebSocketDisconnect):  # already closed by the browser
                pass

    app.add_api_websocket_route(f"{VIEWER_PREFIX}/{{token}}", relay)
    app.add_api_websocket_route(f"{VIEWER_PREFIX}/{{token}}/", relay)
    app.add_api_route(f"{VIEWER_PREFIX}/{{token}}/", page, methods=["GET"], include_in_schema=False)
    app.add_api_route(f"{VIEWER_PREFIX}/{{token}}/{{path:path}}", page_at, methods=["GET"], include_in_schema=False)
    # routes added after the server started go last; Gradio has no catch-all that would
    # shadow them, but move them first anyway so that nothing ever does
    ours = [r for r in app.router.routes if getattr(r, "path", "").startswith(VIEWER_PREFIX + "/")]
    app.router.routes[:] = ours + [r for r in app.router.routes if r not in ours]
