"""``softsense pick``: a local web page on which a person chooses tau sensor sites (human baseline).

The page shows the robot at rest (coloured by actuator group) with its candidate sensor
particles as clickable dots, and a short video of its default periodic motion. The person
clicks exactly tau dots and presses Save; the server checks the choice and writes a
`Placement` JSON (strategy ``"manual"``) that ``softsense experiment --manual-dir`` reads.

Three parts, each in its own module:

- `data`: what the page shows (`build_pick_data` -> `PickData`: the rest picture, the
  candidate dots, the motion GIF), with the datasets' candidate set.
- `page`: the page itself, ``page.html`` / ``page.css`` / ``page.js`` next to it (package
  data), filled in by `render_page` into one self-contained HTML file that works offline.
- `server`: `PickServer` / `serve_picker`, the standard library's `http.server` on
  127.0.0.1 only, hardened against hostile requests (body limit, request timeout, 400 for
  bad JSON, no tracebacks).

Example::

    server = serve_picker("biped2d", budget=5, out="biped2d-tau5.json")
    print(server.url)  # open it in a browser
    server.wait()      # until saved (with exit_after_save=True), stopped or timed out
"""

from .data import (
    CLAMPED_COLOR,
    CROP_MARGIN,
    IMAGE_SIZE,
    MAX_MOTION_S,
    VIDEO_FPS,
    VIDEO_SIZE,
    PickData,
    build_pick_data,
    check_motion_seconds,
    default_out,
    motion_gif,
    motion_seconds,
    picker_candidates,
    task_text,
)
from .page import render_page
from .server import (
    HOST,
    MAX_BODY,
    MAX_ERROR_CHARS,
    REQUEST_TIMEOUT_S,
    PickServer,
    check_port,
    serve_picker,
)

__all__ = [
    "CLAMPED_COLOR",
    "CROP_MARGIN",
    "HOST",
    "IMAGE_SIZE",
    "MAX_BODY",
    "MAX_ERROR_CHARS",
    "MAX_MOTION_S",
    "REQUEST_TIMEOUT_S",
    "VIDEO_FPS",
    "VIDEO_SIZE",
    "PickData",
    "PickServer",
    "build_pick_data",
    "check_motion_seconds",
    "check_port",
    "default_out",
    "motion_gif",
    "motion_seconds",
    "picker_candidates",
    "render_page",
    "serve_picker",
    "task_text",
]
