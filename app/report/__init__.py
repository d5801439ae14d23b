"""The HTML quality report of an estimation result (Förstner ch. 6): ``render_report(doc)``."""

from __future__ import annotations


def render_report(doc: dict, *, title: str | None = None, request: dict | None = None) -> str:
    """The self-contained HTML quality report of the response document ``doc`` of any
    estimation endpoint; ``request``, the request that produced it, adds the picture of the
    data for catalog models (matplotlib is imported on first use)."""
    from .render import render_report as render

    return render(doc, title=title, request=request)


__all__ = ["render_report"]
