"""The app served in this process: ``LocalTransport`` sends httpx requests to an ASGI app
through httpx's (async) ASGI transport, run on a private event loop in a daemon thread. Used by
the client's local mode (``baarda.client.Client()``) and by the batch workers (app/batch.py),
so both get exactly the server's validation, errors and JSON."""

from __future__ import annotations

import asyncio
import threading
from typing import Any

import httpx


class LocalTransport(httpx.BaseTransport):
    """Sends requests to an ASGI app in this process. The loop thread starts at the first
    request; it also works where a loop is already running (notebooks) and never keeps the
    interpreter from exiting. ``close()`` stops the thread (a later request starts a new one)."""

    def __init__(self, app: Any, *, thread_name: str = "baarda-local") -> None:
        # an unhandled error answers 500 (problem+json) as the server would, not a traceback
        self._asgi = httpx.ASGITransport(app=app, raise_app_exceptions=False)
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

    def close(self) -> None:
        with self._lock:
            loop, thread, self._loop, self._thread = self._loop, self._thread, None, None
        if loop is not None and thread is not None:
            loop.call_soon_threadsafe(loop.stop)
            thread.join(10)
            if not thread.is_alive():
                loop.close()
