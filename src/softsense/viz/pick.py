"""``softsense pick``: a local web page on which a person chooses tau sensor sites (human baseline).

The page shows the robot at rest (coloured by actuator group) with its candidate sensor
particles as clickable dots, and a short video of its default periodic motion. The person
clicks exactly tau dots and presses Save; the server checks the choice and writes a
`Placement` JSON (strategy ``"manual"``) that ``softsense experiment --manual-dir`` reads.

Only the standard library serves the page (`http.server` in a background thread), bound to
the loopback interface 127.0.0.1, so nobody else on the network can reach it. The page is one
self-contained HTML file (inline CSS, JS, images): it works without internet access.

The server is hardened against what a hostile local page or program could send: a request
body is at most `MAX_BODY` bytes (413 above), a connection that sends nothing for
`REQUEST_TIMEOUT_S` seconds is dropped, and a body that is not acceptable JSON (a number
beyond Python's int-string limit, nesting deeper than the parser's recursion limit, bad
UTF-8) is a 400 with a short JSON error. No request prints a traceback; the server keeps
serving.

The candidates are those of the datasets: ``choose_candidates(P, min(400, available), seed=0,
exclude=clamped)``, so the saved indices are indices into the same candidate set.

Example::

    server = serve_picker("biped2d", budget=5, out="biped2d-tau5.json")
    print(server.url)  # open it in a browser
    server.wait()      # until saved (with exit_after_save=True), stopped or timed out
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import math
import socket
import sys
import tempfile
import threading
import time
import webbrowser
from dataclasses import dataclass
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from ..placement.placement import Placement
from ..robots.builder import Robot
from ..robots.library import make_robot
from ..sensing.candidates import DEFAULT_NUM_CANDIDATES, choose_candidates
from .frames import label_colors, project, render_frame, view_box

#: The only interface the picker listens on.
HOST = "127.0.0.1"
#: Edge of the rest picture in pixels (the page scales it to the window).
IMAGE_SIZE = 720
#: Pixels of margin kept around the robot when the rest picture is cropped.
CROP_MARGIN = 20
#: Edge of the motion GIF in pixels.
VIDEO_SIZE = 320
#: Frames per simulated second of the motion GIF.
VIDEO_FPS = 25
#: Largest request body the server reads (bytes); a placement is far smaller. Larger: 413.
MAX_BODY = 1 << 16
#: Seconds a connection may stay silent (while the request line, headers or body are due)
#: before the server drops it, so an idle or slow client cannot hold a handler thread.
REQUEST_TIMEOUT_S = 15.0
#: Longest error text put in a JSON answer (characters).
MAX_ERROR_CHARS = 200
#: Longest motion video (simulated s): the default is one period, 0.5-1 s; 10 s is 250
#: frames, already a long wait on a CPU and a page of tens of megabytes.
MAX_MOTION_S = 10.0


def check_port(port: int) -> int:
    """``port`` as an int if it is a TCP port number in [0, 65535] (0: any free one)."""
    if isinstance(port, bool) or not isinstance(port, (int, np.integer)) or not 0 <= port <= 65535:
        raise ValueError(f"port must be an integer in [0, 65535] (0: any free port), got {port!r}")
    return int(port)


def check_motion_seconds(motion_s: float | None) -> float | None:
    """``motion_s`` (simulated s of the motion video) if None or finite in [0, MAX_MOTION_S]."""
    if motion_s is None:
        return None
    try:
        x = float(motion_s)
    except (TypeError, ValueError):
        raise ValueError(f"motion seconds must be a number, got {motion_s!r}") from None
    if not (math.isfinite(x) and 0 <= x <= MAX_MOTION_S):
        raise ValueError(
            f"motion seconds must lie in [0, {MAX_MOTION_S:g}] s (0: no video), got {motion_s!r}"
        )
    return x


CLAMPED_COLOR = np.array([60, 60, 60], np.uint8)


def default_out(robot_name: str, budget: int) -> Path:
    """``ROBOT-tauN.json``: the file name ``softsense experiment --manual-dir`` looks for."""
    return Path(f"{robot_name}-tau{budget}.json")


def picker_candidates(robot: Robot) -> np.ndarray:
    """(N,) sorted particle indices of the candidate sensors, N = min(400, unclamped
    particles): the same seeded set as the datasets'."""
    available = robot.num_particles - len(robot.clamped_indices)
    n = min(DEFAULT_NUM_CANDIDATES, available)
    return choose_candidates(robot.num_particles, n, seed=0, exclude=robot.clamped_indices)


def _robot_colors(robot: Robot) -> np.ndarray:
    """(P, 3) uint8: actuator group colours, passive grey, clamped dark (as ``softsense show``)."""
    colors = label_colors(robot.group)
    colors[robot.clamped] = CLAMPED_COLOR
    return colors


def _png_data_uri(img: np.ndarray) -> str:
    data = iio.imwrite("<bytes>", img, extension=".png")
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def motion_seconds(robot: Robot) -> float:
    """Simulated length of the motion video: one period of the default actuation, at least
    0.5 s and at most 1 s (a few seconds of CPU time for the 2D robots)."""
    return float(min(1.0, max(0.5, 1.0 / max(robot.frequency, 1e-6))))


def motion_gif(
    robot: Robot,
    seconds: float,
    cache_dir: str | Path | None = None,
    device: str | None = None,
    progress: bool = False,
) -> Path:
    """A GIF of ``robot`` under its default periodic actuation for ``seconds`` simulated s.

    Rendered as in ``softsense simulate`` (groups coloured, ground in view, the view follows
    walkers) at `VIDEO_SIZE` px and `VIDEO_FPS` frames/s, and cached in ``cache_dir`` (default:
    ``<tmp>/softsense-pick``) under a name that hashes the robot and the settings, so a second
    start with the same robot is instant.
    """
    from ..sim import as_actuation
    from .frames import write_video
    from .record import record_rollout

    key = hashlib.sha256()
    key.update(robot.name.encode())
    key.update(np.ascontiguousarray(robot.x, np.float64).tobytes())
    key.update(np.ascontiguousarray(robot.group).tobytes())
    key.update(np.ascontiguousarray(robot.clamped).tobytes())
    key.update(repr((robot.phases, robot.frequency, robot.amplitude, robot.meta)).encode())
    key.update(repr((round(seconds, 6), VIDEO_SIZE, VIDEO_FPS)).encode())
    folder = Path(cache_dir) if cache_dir is not None else Path(tempfile.gettempdir())
    if cache_dir is None:
        folder = folder / "softsense-pick"
    path = folder / f"{robot.name}-{key.hexdigest()[:16]}.gif"
    if path.exists() and path.stat().st_size > 0:
        return path
    model, state = robot.finalize(device=device)
    steps = max(1, int(round(seconds / model.dt)))
    act = as_actuation(model, robot.periodic_actuation(steps, model.dt))
    lo, edge = view_box(state.x.numpy(), margin=0.6)
    lo[1] = model.ground_height - 0.08 * edge  # keep the ground in view
    rec = record_rollout(
        model,
        state,
        act,
        _robot_colors(robot),
        (lo, edge),
        fps=VIDEO_FPS,
        size=VIDEO_SIZE,
        desc=f"simulating {robot.name}",
        progress=progress,
        follow=not robot.clamped.any(),
    )
    # Write to a temporary name first, so an interrupted start leaves no broken cache entry.
    tmp = path.with_name(f".{path.stem}-{threading.get_ident()}.gif")
    write_video(tmp, rec.frames, fps=VIDEO_FPS)
    tmp.replace(path)
    return path


@dataclass
class PickData:
    """Everything the page shows and the server needs to write the placement.

    Attributes (N candidates, d = robot dim):
        robot: library name; ``dim``: 2 or 3; ``budget``: tau.
        candidates: (N,) particle indices of the candidate set (sorted).
        rest_positions: (N, d) candidate rest positions (m), rounded to 1 um as in the
            datasets' ``candidate_rest_positions``.
        dots: (N, 3) per candidate: x, y in picture pixels (SVG coordinates of the rest
            picture, y down) and depth in [0, 1] (0 nearest; always 0 in 2D).
        image: the rest picture as a PNG data URI, ``width`` x ``height`` pixels (cropped
            from an `IMAGE_SIZE` px square view).
        video: the motion GIF as a data URI, or None when no video was made.
        video_seconds: simulated seconds in the video.
    """

    robot: str
    dim: int
    budget: int
    candidates: np.ndarray
    rest_positions: np.ndarray
    dots: np.ndarray
    image: str
    width: int
    height: int
    video: str | None
    video_seconds: float

    @property
    def num_candidates(self) -> int:
        return len(self.candidates)


def build_pick_data(
    robot_name: str,
    budget: int,
    motion_s: float | None = None,
    cache_dir: str | Path | None = None,
    device: str | None = None,
    progress: bool = False,
) -> PickData:
    """Build the page data for library robot ``robot_name`` and budget tau = ``budget``.

    ``motion_s``: simulated seconds of the motion GIF (default `motion_seconds`; 0: no video).
    3D robots are drawn in the oblique projection of `softsense.viz.frames.project`.

    Raises:
        ValueError: unknown robot, a budget outside [1, number of candidates], or
            ``motion_s`` outside [0, `MAX_MOTION_S`].
    """
    motion_s = check_motion_seconds(motion_s)
    robot = make_robot(robot_name)
    candidates = picker_candidates(robot)
    budget = int(budget)
    if not 1 <= budget <= len(candidates):
        raise ValueError(
            f"budget must lie in [1, {len(candidates)}] (the candidate sensors of "
            f"{robot_name}), got {budget}"
        )
    lo, edge = view_box(robot.x, margin=0.08)
    scale = IMAGE_SIZE / edge
    # Discs a bit wider than half the lattice spacing, so the body reads as solid material.
    radius = max(1, int(np.ceil(0.75 * robot.spacing * scale)))
    img = render_frame(
        robot.x, _robot_colors(robot), (lo, edge), size=IMAGE_SIZE, ground=0.0, radius=radius
    )
    uv, depth = project(robot.x)
    # Pixel (column, row) of every particle, as render_frame draws them.
    px = np.floor((uv - lo) * scale).astype(np.int64)
    cols, rows = px[:, 0], IMAGE_SIZE - 1 - px[:, 1]
    # Crop the square picture to the robot plus a margin and a strip of ground.
    pad = CROP_MARGIN + radius
    c0, c1 = max(0, cols.min() - pad), min(IMAGE_SIZE, cols.max() + pad + 1)
    ground_row = IMAGE_SIZE - 1 - int(np.floor((0.0 - lo[1]) * scale))
    r0 = max(0, rows.min() - pad)
    r1 = min(IMAGE_SIZE, max(rows.max() + radius, ground_row) + CROP_MARGIN)
    img = np.ascontiguousarray(img[r0:r1, c0:c1])
    # Dots at the centres of the pixels render_frame puts the candidates on.
    dots = np.stack(
        [cols[candidates] - c0 + 0.5, rows[candidates] - r0 + 0.5, depth[candidates]], axis=1
    ).astype(np.float64)
    seconds = motion_seconds(robot) if motion_s is None else float(motion_s)
    video = None
    if seconds > 0:
        gif = motion_gif(robot, seconds, cache_dir=cache_dir, device=device, progress=progress)
        video = "data:image/gif;base64," + base64.b64encode(gif.read_bytes()).decode("ascii")
    return PickData(
        robot=robot_name,
        dim=robot.dim,
        budget=budget,
        candidates=candidates,
        rest_positions=robot.x[candidates].round(6),
        dots=dots,
        image=_png_data_uri(img),
        width=int(img.shape[1]),
        height=int(img.shape[0]),
        video=video,
        video_seconds=seconds if video else 0.0,
    )


def task_text(robot: str, budget: int) -> str:
    """The one-line task the participant is given."""
    sensors = "sensor" if budget == 1 else "sensors"
    return (
        f"Choose where {budget} strain {sensors} should go on {robot} so that a model reading "
        f"only these {budget} {sensors} can reconstruct the robot's full shape and motion."
    )


_CSS = """
* { box-sizing: border-box; }
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 0;
  color: #222; background: #f4f3ef; }
header { padding: 14px 22px 6px; }
h1 { font-size: 20px; margin: 0 0 4px; }
#task { font-size: 16px; margin: 4px 0; max-width: 1100px; }
.how { color: #555; margin: 2px 0; max-width: 1100px; }
main { display: flex; gap: 22px; padding: 8px 22px 22px; align-items: flex-start;
  flex-wrap: wrap; }
#figure { background: #fff; border: 1px solid #ccc; border-radius: 6px; padding: 6px;
  width: min(720px, 96vw); }
#robot { width: 100%; height: auto; max-height: 78vh; display: block; }
#side { width: 340px; display: flex; flex-direction: column; gap: 12px; }
.panel { background: #fff; border: 1px solid #ccc; border-radius: 6px; padding: 10px; }
.panel h2 { font-size: 14px; margin: 0 0 6px; color: #444; }
#motion { width: 100%; display: block; image-rendering: auto; }
#counter { font-size: 22px; font-weight: 600; }
#counter.done { color: #1a7f37; }
#hint { color: #8a5300; min-height: 1.4em; }
#chosen { color: #444; font-family: ui-monospace, monospace; font-size: 13px;
  min-height: 1.4em; word-break: break-word; }
button { font: inherit; padding: 7px 16px; border-radius: 5px; border: 1px solid #888;
  background: #eee; cursor: pointer; }
button.primary { background: #1f6feb; color: #fff; border-color: #1f6feb; font-weight: 600; }
button:disabled { opacity: 0.45; cursor: not-allowed; }
input[type=text] { font: inherit; padding: 5px 8px; width: 100%; border: 1px solid #aaa;
  border-radius: 4px; }
#status { min-height: 1.4em; font-weight: 600; word-break: break-all; }
#status.ok { color: #1a7f37; }
#status.err { color: #c62828; }
.cand { cursor: pointer; fill: #fff; stroke: #222; stroke-width: 1.6; }
.cand:hover { stroke: #1f6feb; stroke-width: 3; }
.cand.on { fill: #ffd400; stroke: #000; stroke-width: 3; r: 8px; }
.legend { color: #555; font-size: 13px; }
"""

_JS = """
"use strict";
const D = JSON.parse(document.getElementById("pick-data").textContent);
const NS = "http://www.w3.org/2000/svg";
const svg = document.getElementById("robot");
const chosen = [];  // candidate indices in the order clicked
let saved = false;
const counter = document.getElementById("counter");
const saveBtn = document.getElementById("save");
const hint = document.getElementById("hint");
const status = document.getElementById("status");

function fmt(v) { return (v * 100).toFixed(1); }

// Far candidates first, so nearer ones lie on top (3D); paler when further away.
const order = D.dots.map((_, i) => i).sort((a, b) => D.dots[b][2] - D.dots[a][2] || a - b);
for (const i of order) {
  const [x, y, depth] = D.dots[i];
  const c = document.createElementNS(NS, "circle");
  c.setAttribute("cx", x);
  c.setAttribute("cy", y);
  c.setAttribute("r", D.dot_radius);
  c.setAttribute("class", "cand");
  c.setAttribute("id", "cand-" + i);
  c.dataset.index = i;
  if (D.dim === 3) c.style.opacity = (1 - 0.55 * depth).toFixed(2);
  const t = document.createElementNS(NS, "title");
  t.textContent = "candidate " + i + " at (" + D.rest[i].map(fmt).join(", ") + ") cm";
  c.appendChild(t);
  c.addEventListener("click", () => toggle(i));
  svg.appendChild(c);
}

function toggle(i) {
  if (saved) return;
  const k = chosen.indexOf(i);
  hint.textContent = "";
  if (k >= 0) {
    chosen.splice(k, 1);
  } else if (chosen.length >= D.budget) {
    hint.textContent = "All " + D.budget + " sensors are chosen: click a yellow one to remove it first.";
    return;
  } else {
    chosen.push(i);
  }
  update();
}

function update() {
  // Unchosen dots in depth order, then the chosen ones on top.
  for (const i of order) {
    const el = document.getElementById("cand-" + i);
    el.classList.toggle("on", chosen.includes(i));
    if (!chosen.includes(i)) svg.appendChild(el);
  }
  for (const i of chosen) svg.appendChild(document.getElementById("cand-" + i));
  if (chosen.length === D.budget && !saved && !hint.textContent) {
    hint.textContent = "All " + D.budget + " chosen: press Save (or change your choice first).";
  }
  counter.textContent = chosen.length + " of " + D.budget + " chosen";
  counter.classList.toggle("done", chosen.length === D.budget);
  saveBtn.disabled = saved || chosen.length !== D.budget;
  document.getElementById("clear").disabled = saved || chosen.length === 0;
  document.getElementById("chosen").textContent = chosen.length
    ? "candidates " + chosen.slice().sort((a, b) => a - b).join(", ") : "none yet";
}

document.getElementById("clear").addEventListener("click", () => {
  chosen.length = 0; hint.textContent = ""; update();
});

saveBtn.addEventListener("click", async () => {
  if (chosen.length !== D.budget || saved) return;
  saveBtn.disabled = true;
  status.className = "";
  status.textContent = "saving...";
  try {
    const r = await fetch("/save", {
      method: "POST",
      headers: {"Content-Type": "application/json"},
      body: JSON.stringify({
        indices: chosen.slice().sort((a, b) => a - b),
        participant: document.getElementById("participant").value.trim(),
      }),
    });
    const answer = await r.json();
    if (!r.ok || !answer.ok) throw new Error(answer.error || ("HTTP " + r.status));
    saved = true;
    status.className = "ok";
    status.textContent = "saved to " + answer.path;
    hint.textContent = answer.stopping ? "Thank you! You can close this page." : "";
    document.getElementById("participant").disabled = true;
  } catch (e) {
    status.className = "err";
    status.textContent = "not saved: " + e.message;
  }
  update();
});

update();
"""


def render_page(data: PickData, participant: str | None = None) -> str:
    """The self-contained HTML page (inline CSS, JS, images) for ``data``."""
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
    return f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>softsense pick: {esc(data.robot)}, {data.budget} sensors</title>
<style>{_CSS}</style>
</head>
<body>
<header>
<h1>Sensor placement: {esc(data.robot)}</h1>
<p id="task">{esc(task_text(data.robot, data.budget))}</p>
<p class="how">Click a dot to put a sensor there, click it again to remove it. Each dot is one
of the {data.num_candidates} candidate sites. When exactly {data.budget} are chosen, press
Save.</p>
</header>
<main>
<div id="figure">
<svg id="robot" viewBox="0 0 {data.width} {data.height}" xmlns="http://www.w3.org/2000/svg"
 role="img" aria-label="{esc(data.robot)} at rest with candidate sensor sites">
<image href="{data.image}" x="0" y="0" width="{data.width}" height="{data.height}"/>
</svg>
<div class="legend">{esc(at_rest)}. Colours are the actuators (each colour one muscle group);
grey is passive material, dark grey is clamped. White dots: candidate sites; yellow: chosen.
</div>
</div>
<div id="side">
<div class="panel">
<div id="counter" aria-live="polite">0 of {data.budget} chosen</div>
<div id="chosen"></div>
<div id="hint" aria-live="polite"></div>
<p><label for="participant">Your name or participant ID (optional)</label>
<input type="text" id="participant" value="{esc(participant or "")}"></p>
<p><button id="save" class="primary" disabled>Save</button>
<button id="clear" disabled>Clear</button></p>
<div id="status" aria-live="polite"></div>
</div>
<div class="panel"><h2>How it moves</h2>{video}</div>
</div>
</main>
<script id="pick-data" type="application/json">{payload}</script>
<script>{_JS}</script>
</body>
</html>
"""


class PickServer:
    """A running picker: the HTTP server on 127.0.0.1 in a background thread.

    Attributes:
        host, port: where it listens (``port`` is the bound one, also when 0 was asked for).
        url: the page address to open.
        out: where the placement is written.
        placement: the saved `Placement`, None until a save succeeded.
        data: the `PickData` the page shows.

    Use `stop` (idempotent) to end it, `wait` to block until it ended; as a context manager it
    stops on exit. With ``exit_after_save`` it stops by itself shortly after a successful save;
    with ``timeout_s`` after that many seconds. ``request_timeout_s`` (> 0): a connection
    silent for that long is dropped (default `REQUEST_TIMEOUT_S`).
    """

    def __init__(
        self,
        data: PickData,
        out: str | Path,
        port: int = 0,
        participant: str | None = None,
        exit_after_save: bool = False,
        timeout_s: float | None = None,
        request_timeout_s: float = REQUEST_TIMEOUT_S,
    ) -> None:
        if not (isinstance(request_timeout_s, (int, float)) and 0 < request_timeout_s < 1e6):
            raise ValueError(f"request_timeout_s must be > 0 seconds, got {request_timeout_s!r}")
        if timeout_s is not None and not (
            isinstance(timeout_s, (int, float)) and math.isfinite(timeout_s)
        ):
            raise ValueError(f"timeout_s must be a finite number of seconds, got {timeout_s!r}")
        port = check_port(port)
        self.request_timeout_s = float(request_timeout_s)
        self.data = data
        self.out = Path(out)
        self.participant = participant
        self.exit_after_save = exit_after_save
        self.placement: Placement | None = None
        self.started_at = time.time()
        self.timed_out = False
        self._page = render_page(data, participant).encode("utf-8")
        self._lock = threading.Lock()
        self._stopping = False
        self._stopped = threading.Event()
        self._saved = threading.Event()
        try:
            self._httpd = _QuietHTTPServer((HOST, int(port)), _make_handler(self))
        except OSError as e:
            raise ValueError(f"cannot listen on {HOST}:{port}: {e.strerror or e}") from None
        self._httpd.daemon_threads = True
        self.host, self.port = self._httpd.server_address[:2]
        self._thread = threading.Thread(
            target=self._httpd.serve_forever, name="softsense-pick", daemon=True
        )
        self._thread.start()
        self._timer: threading.Timer | None = None
        if timeout_s is not None and timeout_s > 0:
            self._timer = threading.Timer(timeout_s, self._on_timeout)
            self._timer.daemon = True
            self._timer.start()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    @property
    def saved(self) -> bool:
        """Whether a placement was saved."""
        return self._saved.is_set()

    @property
    def running(self) -> bool:
        return not self._stopped.is_set()

    def _on_timeout(self) -> None:
        self.timed_out = True
        self.stop()

    def stop(self) -> None:
        """Stop serving and close the socket (safe to call more than once, from any thread
        but a request handler's own, which should use a timer as `save` does)."""
        with self._lock:
            if self._stopping:
                return
            self._stopping = True
        if self._timer is not None:
            self._timer.cancel()
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5)
        self._stopped.set()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the server stopped (or ``timeout`` s passed); True if it stopped."""
        return self._stopped.wait(timeout)

    def __enter__(self) -> PickServer:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def page(self) -> bytes:
        """The HTML page, UTF-8."""
        return self._page

    def save(self, payload: object) -> Placement:
        """Validate a request ``payload`` (``{"indices": [...], "participant": "..."}``) and
        write the placement to `out`. Raises ``ValueError`` naming the problem."""
        if not isinstance(payload, dict):
            raise ValueError("expected a JSON object with 'indices'")
        indices = payload.get("indices")
        n, budget = self.data.num_candidates, self.data.budget
        if not isinstance(indices, list) or not all(
            isinstance(i, int) and not isinstance(i, bool) for i in indices
        ):
            raise ValueError("'indices' must be a list of integer candidate indices")
        if len(set(indices)) != len(indices):
            raise ValueError(f"candidate indices must be unique, got {sorted(indices)}")
        if len(indices) != budget:
            raise ValueError(f"choose exactly {budget} sensors, got {len(indices)}")
        bad = [i for i in indices if not 0 <= i < n]
        if bad:
            raise ValueError(f"candidate index {bad[0]} is outside [0, {n})")
        participant = payload.get("participant")
        if not isinstance(participant, str) or not participant.strip():
            participant = self.participant
        idx = sorted(indices)
        placement = Placement(
            indices=idx,
            budget=budget,
            strategy="manual",
            robot=self.data.robot,
            rest_positions=self.data.rest_positions[idx].tolist(),
            settings={
                "tool": "softsense pick",
                "participant": participant.strip()[:200] if participant else None,
                "num_candidates": n,
                "candidate_seed": 0,
                "particles": self.data.candidates[idx].tolist(),
                "seconds_to_choose": round(time.time() - self.started_at, 1),
                "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            },
        )
        with self._lock:
            if self._stopping:
                raise ValueError("the picker is shutting down")
            placement.save(self.out)
            self.placement = placement
            self._saved.set()
        if self.exit_after_save:
            # Give the handler time to send its answer before the server goes away.
            t = threading.Timer(0.3, self.stop)
            t.daemon = True
            t.start()
        return placement


class _QuietHTTPServer(ThreadingHTTPServer):
    """A `ThreadingHTTPServer` that prints no traceback for a request gone wrong: a client
    that went away or timed out is ignored, anything else is one line on stderr."""

    daemon_threads = True

    def handle_error(self, request, client_address) -> None:
        err = sys.exc_info()[1]
        if isinstance(err, (ConnectionError, TimeoutError, socket.timeout)):
            return
        text = " ".join(f"{type(err).__name__}: {err}".split())[:MAX_ERROR_CHARS]
        print(f"softsense pick: a request failed ({text}); still serving", file=sys.stderr)


def _short(text: str) -> str:
    """One line of at most `MAX_ERROR_CHARS` characters."""
    text = " ".join(str(text).split())
    return text if len(text) <= MAX_ERROR_CHARS else text[: MAX_ERROR_CHARS - 3] + "..."


def _make_handler(server: PickServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        """GET / -> the page; POST /save -> validate and write the placement."""

        server_version = "softsense-pick"
        protocol_version = "HTTP/1.1"
        # Socket timeout (s) of each connection: `StreamRequestHandler.setup` applies it, and
        # `handle_one_request` closes the connection quietly when a read times out.
        timeout = server.request_timeout_s

        def log_message(self, format: str, *args) -> None:
            pass  # keep the terminal for what the CLI prints

        def _send(self, status: int, body: bytes, content_type: str) -> None:
            self.send_response(status)
            self.send_header("Content-Type", content_type)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            if self.close_connection:
                self.send_header("Connection", "close")
            self.end_headers()
            self.wfile.write(body)
            self.wfile.flush()

        def _json(self, status: int, obj: dict) -> None:
            self._send(status, json.dumps(obj).encode(), "application/json")

        def _refuse(self, status: int, error: str) -> None:
            """Answer an error before the request body was read: the unread body would be
            taken for the next request, so the connection closes after the answer."""
            self.close_connection = True
            self._json(status, {"ok": False, "error": error})

        def _host_ok(self) -> bool:
            # Refuse other Host names (DNS rebinding: a web site resolving its name to us).
            host = (self.headers.get("Host") or "").rsplit(":", 1)[0]
            return host in ("127.0.0.1", "localhost")

        def do_GET(self) -> None:
            if not self._host_ok():
                self._json(HTTPStatus.FORBIDDEN, {"ok": False, "error": "bad Host header"})
                return
            path = self.path.split("?", 1)[0]
            if path in ("/", "/index.html"):
                self._send(HTTPStatus.OK, server.page(), "text/html; charset=utf-8")
            elif path == "/favicon.ico":
                self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
            else:
                self._json(HTTPStatus.NOT_FOUND, {"ok": False, "error": "not found"})

        def do_POST(self) -> None:
            if not self._host_ok():
                self._refuse(HTTPStatus.FORBIDDEN, "bad Host header")
                return
            if self.path.split("?", 1)[0] != "/save":
                self._refuse(HTTPStatus.NOT_FOUND, "not found")
                return
            # A JSON content type cannot be sent cross-site without a CORS preflight, which
            # this server never grants: other web pages cannot save on a participant's behalf.
            ctype = (self.headers.get("Content-Type") or "").split(";", 1)[0].strip().lower()
            if ctype != "application/json":
                self._refuse(
                    HTTPStatus.UNSUPPORTED_MEDIA_TYPE, "send the placement as application/json"
                )
                return
            # Only plain digits: int() would also take "+5", " 5", "5_000" and a 5000-digit
            # string would raise; the length of the digit string bounds the value first.
            raw_length = (self.headers.get("Content-Length") or "").strip()
            digits = raw_length.lstrip("0")
            if not (raw_length.isascii() and raw_length.isdigit()) or not digits:
                self._refuse(HTTPStatus.BAD_REQUEST, "bad request size (send a Content-Length)")
                return
            length = int(digits) if len(digits) <= 12 else MAX_BODY + 1
            if length > MAX_BODY:
                self._refuse(
                    HTTPStatus.REQUEST_ENTITY_TOO_LARGE,
                    f"request body above the {MAX_BODY}-byte limit",
                )
                return
            body = self.rfile.read(length)
            if len(body) < length:  # the client closed early
                self.close_connection = True
                return
            try:
                payload = json.loads(body)
            except RecursionError:
                self._json(HTTPStatus.BAD_REQUEST, {"ok": False, "error": "JSON nested too deeply"})
                return
            except ValueError as e:  # JSONDecodeError, bad UTF-8, a number beyond int limits
                self._json(HTTPStatus.BAD_REQUEST, {"ok": False, "error": _short(f"not JSON: {e}")})
                return
            try:
                server.save(payload)
            except (ValueError, RecursionError) as e:
                self._json(HTTPStatus.BAD_REQUEST, {"ok": False, "error": _short(e)})
                return
            except OSError as e:
                self._json(
                    HTTPStatus.INTERNAL_SERVER_ERROR,
                    {"ok": False, "error": _short(f"cannot write {server.out}: {e}")},
                )
                return
            self._json(
                HTTPStatus.OK,
                {
                    "ok": True,
                    "path": str(server.out.resolve()),
                    "stopping": server.exit_after_save,
                },
            )

    return Handler


def serve_picker(
    robot_name: str,
    budget: int,
    out: str | Path | None = None,
    port: int = 0,
    open_browser: bool = False,
    participant: str | None = None,
    exit_after_save: bool = False,
    timeout_s: float | None = None,
    motion_s: float | None = None,
    cache_dir: str | Path | None = None,
    device: str | None = None,
    progress: bool = False,
    request_timeout_s: float = REQUEST_TIMEOUT_S,
) -> PickServer:
    """Build the page for ``robot_name`` and tau = ``budget`` and serve it on 127.0.0.1.

    Args:
        out: placement JSON to write (default ``ROBOT-tauN.json`` in the working directory).
        port: TCP port; 0 picks a free one (see the returned server's ``port`` / ``url``).
        open_browser: open the page in the default web browser.
        participant: stored in the placement's ``settings["participant"]`` (the page may
            override it with a name typed in).
        exit_after_save: stop by itself shortly after the first successful save.
        timeout_s: stop by itself after this many seconds (None: never).
        motion_s: simulated seconds of the motion video (default `motion_seconds`, 0: none);
            the video is cached in ``cache_dir`` (default ``<tmp>/softsense-pick``).
        device: Warp device for the motion simulation (default: cuda if present).
        progress: show a progress bar on stderr while simulating the motion.
        request_timeout_s: drop a connection silent for this many seconds.

    Returns:
        The running `PickServer`; call ``stop()`` (or use it as a context manager) to end it.

    Raises:
        ValueError: a bad argument (checked before the page is built), or the port is taken.
    """
    check_port(port)
    check_motion_seconds(motion_s)
    if not (isinstance(request_timeout_s, (int, float)) and request_timeout_s > 0):
        raise ValueError(f"request_timeout_s must be > 0 seconds, got {request_timeout_s!r}")
    data = build_pick_data(
        robot_name, budget, motion_s=motion_s, cache_dir=cache_dir, device=device, progress=progress
    )
    server = PickServer(
        data,
        default_out(robot_name, data.budget) if out is None else out,
        port=port,
        participant=participant,
        exit_after_save=exit_after_save,
        timeout_s=timeout_s,
        request_timeout_s=request_timeout_s,
    )
    if open_browser:
        try:
            webbrowser.open(server.url)
        except Exception as e:  # no browser is not an error: the URL is printed
            print(f"softsense: could not open a browser ({e})", file=sys.stderr)
    return server
