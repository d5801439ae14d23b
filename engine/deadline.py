"""A cooperative wall-clock deadline for engine work.

Python cannot stop a thread from outside. The web layer therefore sets a deadline (a context
variable, per worker thread) and the engine's iteration loops call ``check_deadline()``: past
the deadline the computation raises ``DeadlineExceeded`` and ends at its next iteration, so an
abandoned request does not keep a core busy. Without a deadline (library use) the check is free.
``DeadlineExceeded`` is deliberately not an ``EngineError``: code that tolerates failed
estimates (Monte Carlo samples, RANSAC hypotheses) must not swallow it.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

_deadline: ContextVar[float | None] = ContextVar("baarda_deadline", default=None)


class DeadlineExceeded(Exception):
    """The computation passed its wall-clock deadline."""


@contextmanager
def deadline_after(seconds: float | None) -> Iterator[None]:
    """Within the block, ``check_deadline()`` raises once ``seconds`` have passed."""
    token = _deadline.set(None if seconds is None else time.monotonic() + seconds)
    try:
        yield
    finally:
        _deadline.reset(token)


def check_deadline() -> None:
    """Raise ``DeadlineExceeded`` when the current deadline (if any) has passed."""
    limit = _deadline.get()
    if limit is not None and time.monotonic() > limit:
        raise DeadlineExceeded("the computation passed its deadline")
