"""HTML pages from the jinja2 templates of ``report/templates`` (autoescaped, self-contained).

Every text that reaches a page goes through jinja2's autoescape, so a patient id such
as ``<script>`` shows as text. Pictures are inlined as ``data:`` PNGs, the viewer's data
as JSON in a ``<script type="application/json">`` block (``tojson`` escapes ``<``, ``>``
and ``&``), and a Content-Security-Policy meta tag forbids the page any request but
``data:`` images.
"""

from __future__ import annotations

import datetime as _dt
import os
from functools import lru_cache
from pathlib import Path

from heartsteer import __version__
from heartsteer.io.atomic import atomic_path

__all__ = ["environment", "render", "write_page"]


@lru_cache(maxsize=1)
def environment():
    """The jinja2 environment: package templates, autoescape on, undefined names are errors."""
    import jinja2

    return jinja2.Environment(
        loader=jinja2.PackageLoader("heartsteer.report", "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )


def render(template: str, **context) -> str:
    """Render a template with ``version`` and ``created`` (UTC) added to the context."""
    context.setdefault("version", __version__)
    context.setdefault("created", _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"))
    return environment().get_template(template).render(**context)


def write_page(path: str | os.PathLike[str], html: str) -> Path:
    """Write a page atomically (UTF-8)."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(html, encoding="utf-8")
    return path
