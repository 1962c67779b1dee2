"""The data of the pick page: the robot at rest, its candidate sites and a motion video.

`build_pick_data` turns a library robot and a budget tau into a `PickData`: the rest picture
(PNG), the candidate dots in its pixel coordinates, their rest positions and a GIF of the
default periodic motion (cached, see `motion_gif`). The candidates are those of the datasets:
``choose_candidates(P, min(400, available), seed=0, exclude=clamped)``, so the indices the
page returns are indices into the same candidate set.
"""

from __future__ import annotations

import base64
import hashlib
import math
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from ...robots.builder import Robot
from ...robots.library import make_robot
from ...sensing.candidates import DEFAULT_NUM_CANDIDATES, choose_candidates
from ..frames import label_colors, project, render_frame, view_box

#: Edge of the rest picture in pixels (the page scales it to the window).
IMAGE_SIZE = 720
#: Pixels of margin kept around the robot when the rest picture is cropped.
CROP_MARGIN = 20
#: Edge of the motion GIF in pixels.
VIDEO_SIZE = 320
#: Frames per simulated second of the motion GIF.
VIDEO_FPS = 25
#: Longest motion video (simulated s): the default is one period, 0.5-1 s; 10 s is 250
#: frames, already a long wait on a CPU and a page of tens of megabytes.
MAX_MOTION_S = 10.0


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
    from ...sim import as_actuation
    from ..frames import write_video
    from ..record import record_rollout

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
