"""The HTML of racfmu: jinja2 templates (package data) and one stylesheet.

Every page racfmu writes (the study report, the campaign report, each FMU's
``documentation/index.html``) is a template of this folder rendered with autoescaping on:
text from a model, a spec or an error message cannot become markup. Each page links
:data:`STYLESHEET`, written beside it by :func:`write_page` (or, inside an FMU, by the
FMU's writer from :func:`stylesheet`); figures are referenced by relative path.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any

import jinja2

#: The one stylesheet, beside every page.
STYLESHEET = "racfmu.css"


@lru_cache(maxsize=1)
def _environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.PackageLoader("racfmu", "templates"),
        autoescape=True, undefined=jinja2.StrictUndefined,
        trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True)


def render(name: str, **context: Any) -> str:
    """The page of template ``name`` (e.g. ``"study.html.j2"``) for ``context``.

    Raises
    ------
    jinja2.UndefinedError
        The template reads a name that ``context`` does not give (StrictUndefined: never
        an empty cell in silence).
    """
    return _environment().get_template(name).render(stylesheet=STYLESHEET, **context)


def stylesheet() -> str:
    """The text of :data:`STYLESHEET`."""
    return resources.files("racfmu.templates").joinpath(STYLESHEET).read_text()


def write_page(folder: Path, name: str, page: str = "index.html", **context: Any) -> Path:
    """Render ``name`` into ``folder/page`` with the stylesheet beside it; returns the page."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / STYLESHEET).write_text(stylesheet())
    path = folder / page
    path.write_text(render(name, **context))
    return path
