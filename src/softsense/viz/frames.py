"""Render particle frames to RGB images and write GIF/MP4 videos (NumPy + imageio).

The renderer splats each particle as a small disc into an image; 3D scenes use an oblique
orthographic projection with depth shading. Colours come from a per-particle scalar field
(speed, strain channel, ...) through a colormap, or from integer labels (actuator groups).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import imageio.v3 as iio
import numpy as np

#: Distinct colours for integer labels (actuator groups); label -1 (passive) is grey.
LABEL_COLORS = np.array(
    [
        [230, 85, 13],
        [49, 130, 189],
        [49, 163, 84],
        [117, 107, 177],
        [222, 45, 38],
        [253, 174, 107],
        [107, 174, 214],
        [161, 217, 155],
    ],
    dtype=np.uint8,
)
PASSIVE_COLOR = np.array([150, 150, 150], np.uint8)
BACKGROUND = np.array([250, 250, 247], np.uint8)
GROUND_COLOR = np.array([90, 80, 70], np.uint8)


def label_colors(labels: np.ndarray) -> np.ndarray:
    """(P,) int labels -> (P, 3) uint8 colours; -1 is grey."""
    labels = np.asarray(labels)
    out = np.empty((len(labels), 3), np.uint8)
    out[:] = PASSIVE_COLOR
    active = labels >= 0
    out[active] = LABEL_COLORS[labels[active] % len(LABEL_COLORS)]
    return out


def field_colors(values: np.ndarray, vmin: float | None = None, vmax: float | None = None):
    """(P,) scalars -> (P, 3) uint8 colours on a blue-white-red ramp (viridis-like ramps need
    matplotlib; this keeps the renderer dependency-free)."""
    v = np.asarray(values, np.float64)
    lo = np.nanmin(v) if vmin is None else vmin
    hi = np.nanmax(v) if vmax is None else vmax
    t = np.clip((v - lo) / max(hi - lo, 1e-12), 0.0, 1.0)[:, None]
    blue, white, red = np.array([59, 76, 192]), np.array([240, 240, 240]), np.array([180, 4, 38])
    rgb = np.where(t < 0.5, blue + (white - blue) * (2 * t), white + (red - white) * (2 * t - 1))
    return rgb.astype(np.uint8)


def project(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P, d) positions -> (P, 2) image-plane coordinates and (P,) depth in [0, 1].

    2D is drawn as is; 3D uses an oblique view: ``(x + 0.35 z, y + 0.25 z)``.
    """
    x = np.asarray(x, np.float64)
    if x.shape[1] == 2:
        return x, np.zeros(len(x))
    u = x[:, 0] + 0.35 * x[:, 2]
    v = x[:, 1] + 0.25 * x[:, 2]
    z = x[:, 2]
    depth = (z - z.min()) / max(np.ptp(z), 1e-12)
    return np.stack([u, v], axis=1), depth


def view_box(
    x: np.ndarray, margin: float = 0.15, min_size: float = 0.0
) -> tuple[np.ndarray, float]:
    """A square view (lower-left corner, edge length in projected metres) framing positions
    ``x`` (P, d) with a relative ``margin`` on every side."""
    uv, _ = project(x)
    lo, hi = uv.min(axis=0), uv.max(axis=0)
    size = max(float(np.max(hi - lo)) * (1 + 2 * margin), min_size, 1e-6)
    centre = (lo + hi) / 2
    return centre - size / 2, size


def render_frame(
    x: np.ndarray,
    colors: np.ndarray,
    view: tuple[np.ndarray, float] | float,
    size: int = 256,
    ground: float | None = None,
    radius: int = 1,
    markers: np.ndarray | None = None,
) -> np.ndarray:
    """Draw particles at ``x`` (P, d) metres into a (size, size, 3) uint8 image.

    Args:
        colors: (P, 3) uint8 per-particle colours.
        view: ``(lower_left (2,), edge)`` of the shown square in projected metres (see
            `view_box`), or a single number ``L`` for the square ``[0, L]^2``.
        ground: height of the ground line (m), drawn when given.
        radius: disc radius in pixels.
        markers: optional indices of particles drawn as yellow discs with a black ring
            (sensor positions).
    """
    if np.isscalar(view):
        view = (np.zeros(2), float(view) * (1.35 if x.shape[1] == 3 else 1.0))
    lo, edge = view
    img = np.empty((size, size, 3), np.uint8)
    img[:] = BACKGROUND
    uv, depth = project(x)
    scale = size / edge
    px = np.floor((uv - lo) * scale).astype(np.int64)
    col = px[:, 0]
    row = size - 1 - px[:, 1]
    shade = (1.0 - 0.45 * depth)[:, None]
    cols = (colors.astype(np.float64) * shade).astype(np.uint8)
    # Draw far particles first so near ones cover them.
    order = np.argsort(-depth, kind="stable")
    if ground is not None:
        g = size - 1 - int(np.floor((ground - lo[1]) * scale))
        if g < size:
            g = max(g, 0)
            img[g:, :] = (0.6 * BACKGROUND + 0.4 * GROUND_COLOR).astype(np.uint8)
            img[g, :] = GROUND_COLOR
            # Tick marks every 10 cm, so motion stays visible when the view follows the robot.
            first = np.ceil(lo[0] / 0.1) * 0.1
            for tick in np.arange(first, lo[0] + edge, 0.1):
                c = int(np.floor((tick - lo[0]) * scale))
                img[g : min(size, g + max(3, size // 64)), max(c, 0) : c + 1] = GROUND_COLOR
    for dr in range(-radius, radius + 1):
        for dc in range(-radius, radius + 1):
            if dr * dr + dc * dc > radius * radius + radius:
                continue
            r, c = row[order] + dr, col[order] + dc
            ok = (r >= 0) & (r < size) & (c >= 0) & (c < size)
            img[r[ok], c[ok]] = cols[order][ok]
    if markers is not None and len(markers):
        for idx in np.asarray(markers):
            r0, c0 = row[idx], col[idx]
            for dr in range(-3, 4):
                for dc in range(-3, 4):
                    d2 = dr * dr + dc * dc
                    r, c = r0 + dr, c0 + dc
                    if 0 <= r < size and 0 <= c < size and d2 <= 10:
                        img[r, c] = (0, 0, 0) if d2 >= 5 else (255, 230, 0)
    return img


def write_video(path: str | Path, frames: Sequence[np.ndarray], fps: int = 25) -> Path:
    """Write frames to ``path`` (.gif or .mp4, by extension) and return the path.

    MP4 goes through imageio-ffmpeg (a dependency), GIF through Pillow. MP4 frames are padded
    to even sizes for H.264.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not frames:
        raise ValueError("no frames to write")
    stack = np.stack(frames)
    if path.suffix.lower() == ".gif":
        iio.imwrite(path, stack, duration=1000.0 / fps, loop=0)
    elif path.suffix.lower() == ".mp4":
        pad = ((0, 0), (0, stack.shape[1] % 2), (0, stack.shape[2] % 2), (0, 0))
        iio.imwrite(path, np.pad(stack, pad, mode="edge"), fps=fps, codec="libx264")
    else:
        raise ValueError(f"unsupported video format {path.suffix!r}: use .gif or .mp4")
    return path
