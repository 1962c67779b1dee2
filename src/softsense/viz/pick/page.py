"""The pick page: ``page.html`` filled in with a `PickData`, its CSS and JS inlined.

The page's markup, style and script are package data next to this module (``page.html``,
``page.css``, ``page.js``), read with `importlib.resources`, so they are found in a wheel,
an editable install or a zip alike. ``page.html`` is a `string.Template`: ``$name`` marks a
value that `render_page` fills in, already escaped for HTML (``$$`` is a literal dollar). The
result is one self-contained HTML file (inline CSS, JS and images) that works offline; the
script reads its data from the page's ``<script id="pick-data" type="application/json">``.
"""

from __future__ import annotations

import html
import json
from functools import cache
from importlib.resources import files
from string import Template

import numpy as np

from .data import PickData, task_text

#: The page's files, package data of `softsense.viz.pick`.
ASSETS = ("page.html", "page.css", "page.js")


@cache
def asset(name: str) -> str:
    """The text of the page file ``name`` (one of `ASSETS`), read from the installed package."""
    if name not in ASSETS:
        raise ValueError(f"unknown pick page file {name!r}; one of {', '.join(ASSETS)}")
    return (files(__package__) / name).read_text(encoding="utf-8")


def render_page(data: PickData, participant: str | None = None) -> str:
    """The self-contained HTML page (inline CSS, JS, images) for ``data``.

    ``participant`` pre-fills the name field (the person may change it).
    """
    page_data = {
        "robot": data.robot,
        "dim": data.dim,
        "budget": data.budget,
        "num_candidates": data.num_candidates,
        "dots": np.round(data.dots, 2).tolist(),
        "rest": data.rest_positions.tolist(),
        "dot_radius": 5,
    }
    # "</" inside a <script> would end it early; JSON allows the escaped form.
    payload = json.dumps(page_data, separators=(",", ":")).replace("</", "<\\/")
    esc = html.escape
    view = "an oblique view of the 3D robot (paler dots lie further back)" if data.dim == 3 else ""
    at_rest = f"The robot at rest{', ' + view if view else ''}"
    if data.video:
        video = (
            f'<img id="motion" src="{data.video}" alt="{esc(data.robot)} moving">'
            f'<div class="legend">{data.video_seconds:.1f} s of its default periodic motion, '
            "looping.</div>"
        )
    else:
        video = '<div class="legend">No motion video.</div>'
    return Template(asset("page.html")).substitute(
        robot=esc(data.robot),
        budget=int(data.budget),
        num_candidates=int(data.num_candidates),
        task=esc(task_text(data.robot, data.budget)),
        width=int(data.width),
        height=int(data.height),
        image=esc(data.image),
        at_rest=esc(at_rest),
        participant=esc(participant or ""),
        video=video,
        payload=payload,
        css=asset("page.css"),
        js=asset("page.js"),
    )
