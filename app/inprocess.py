"""The app served in this process: ``LocalTransport`` sends httpx requests to an ASGI app
through httpx's (async) ASGI transport, run on a private event loop in a daemon thread. Used by
the client's local mode (``baarda.client.Client()``) and by the batch workers (app/batch.py),
so both get exactly the server's validation, errors and JSON."""

from __future__ import annotations

import asyncio
import threading
from typing import Any
from urllib.parse import unquote

import httpx


class LocalTransport(httpx.BaseTransport):
    """Sends requests to an ASGI app in this process. The loop thread starts at the first
    request; it also works where a loop is already running (notebooks) and never keeps the
    interpreter from exiting. ``close()`` stops the thread (a later request starts a new one)."""

    def __init__(self, app: Any, *, thread_name: str = "baarda-local") -> None:
        # an unhandled error answers 500 (problem+json) as the server would, not a traceback
        self._asgi = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        self._app = app
        self._own_loop: asyncio.AbstractEventLoop | None = None
        self._thread_name = thread_name
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def _started(self) -> asyncio.AbstractEventLoop:
        with self._lock:
            if self._loop is None:
                self._loop = asyncio.new_event_loop()
                self._thread = threading.Thread(target=self._loop.run_forever, daemon=True,
                                                name=self._thread_name)
                self._thread.start()
            return self._loop

    async def _send(self, request: httpx.Request) -> httpx.Response:
        response = await self._asgi.handle_async_request(request)
        content = await response.aread()
        return httpx.Response(response.status_code, headers=response.headers, content=content)

    def handle_request(self, request: httpx.Request) -> httpx.Response:
        body = request.read()
        forwarded = httpx.Request(request.method, request.url, headers=request.headers,
                                  content=body)
        return asyncio.run_coroutine_threadsafe(self._send(forwarded), self._started()).result()

    def post(self, raw_path: bytes, query: bytes, headers: list[tuple[bytes, bytes]],
             body: bytes, method: str = "POST") -> tuple[int, list[tuple[str, str]], bytes]:
        """``body`` POSTed (or sent with ``method``) to ``raw_path`` (percent-encoded)
        straight through the ASGI app:
        the status, headers and body of its answer. No httpx request or response objects;
        without an event loop running in the calling thread (a worker process's), the app
        runs on a private loop of this thread — no hop to the loop thread."""
        try:
            asyncio.get_running_loop()
        except RuntimeError:
            if self._own_loop is None:
                self._own_loop = asyncio.new_event_loop()
            return self._own_loop.run_until_complete(
                self._post(raw_path, query, headers, body, method))
        return asyncio.run_coroutine_threadsafe(self._post(raw_path, query, headers, body,
                                                           method), self._started()).result()

    @property
    def app(self) -> Any:
        """The ASGI app served."""
        return self._app

    async def post_async(self, raw_path: bytes, query: bytes,
                         headers: list[tuple[bytes, bytes]], body: bytes,
                         method: str = "POST") -> tuple[int, list[tuple[str, str]], bytes]:
        """``post`` from a coroutine on the caller's own event loop (e.g. the app's
        lifespan): no loop or thread of this transport."""
        return await self._post(raw_path, query, headers, body, method)

    async def _post(self, raw_path: bytes, query: bytes, headers: list[tuple[bytes, bytes]],
                    body: bytes, method: str) -> tuple[int, list[tuple[str, str]], bytes]:
        path = unquote(raw_path.decode("latin-1"))
        scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1",
                 "method": method, "scheme": "http", "path": path, "raw_path": raw_path,
                 "query_string": query, "root_path": "", "client": ("127.0.0.1", 123),
                 "server": ("baarda.worker", 80), "state": {},
                 "headers": [(b"host", b"baarda.worker"),
                             (b"content-length", str(len(body)).encode("ascii")),
                             *((k.lower(), v) for k, v in headers
                               if k.lower() not in (b"host", b"content-length"))]}
        sent = False
        status, out_headers, chunks = 500, [], []

        async def receive() -> dict[str, Any]:
            nonlocal sent
            if not sent:
                sent = True
                return {"type": "http.request", "body": body, "more_body": False}
            await asyncio.Event().wait()         # the client never disconnects
            return {"type": "http.disconnect"}  # pragma: no cover

        async def send(message: dict[str, Any]) -> None:
            nonlocal status, out_headers
            if message["type"] == "http.response.start":
                status = message["status"]
                out_headers = [(k.decode("latin-1"), v.decode("latin-1"))
                               for k, v in message.get("headers", ())]
            elif message["type"] == "http.response.body":
                chunks.append(message.get("body", b""))

        try:
            await self._app(scope, receive, send)
        except Exception:      # the app's ServerErrorMiddleware answered 500 already
            if not chunks:
                status, out_headers = 500, []
        return status, out_headers, b"".join(chunks)

    def close(self) -> None:
        with self._lock:
            loop, thread, self._loop, self._thread = self._loop, self._thread, None, None
        if loop is not None and thread is not None:
            loop.call_soon_threadsafe(loop.stop)
            thread.join(10)
            if not thread.is_alive():
                loop.close()
