"""Report figures (matplotlib, Agg): convergence curves, theta evolution, placement pictures,
per-sensor contribution maps (Fig. 4 left of the paper) and latent traversals (Fig. 4 right).

Every function writes one PNG and returns its path. Figures are built on a bare
`matplotlib.figure.Figure` with an Agg canvas rather than through ``pyplot``: no global backend
switch, no figure registry to leak, and safe to call from worker threads.

3D positions are drawn with the oblique projection of `softsense.viz.frames.project`, so the
pictures match the rendered videos.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .frames import project

#: Line colours per method, so a method has the same colour in every plot.
METHOD_COLORS = {
    "learned": "#d62728",
    "learned_theta": "#ff9896",
    "greedy_only": "#e377c2",
    "learned_retrain": "#8c564b",
    "random": "#7f7f7f",
    "qr": "#1f77b4",
    "variance": "#2ca02c",
    "farthest_point": "#9467bd",
    "manual": "#ff7f0e",
    "full": "#000000",
}
_EXTRA_COLORS = ("#8c564b", "#e377c2", "#bcbd22", "#17becf")


def _method_color(method: str) -> str:
    if method in METHOD_COLORS:
        return METHOD_COLORS[method]
    return _EXTRA_COLORS[sum(map(ord, method)) % len(_EXTRA_COLORS)]


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", bbox_inches="tight")
    return path


def robot_rest(robot_name: str, grasp: bool = False) -> np.ndarray:
    """(P, d) rest positions (m) of the library robot ``robot_name``; ``grasp``: built as the
    grasp datasets build it (`softsense.data.grasp.GRIPPER_PARAMS`, for gripper2d)."""
    from softsense.robots import make_robot  # viz sits right of robots in the flow

    if grasp:
        from softsense.data.grasp import GRIPPER_PARAMS

        return np.asarray(make_robot(robot_name, **GRIPPER_PARAMS).x, np.float64)
    return np.asarray(make_robot(robot_name).x, np.float64)


def body_positions(robot_name: str, data: str | Path | None = None) -> np.ndarray | None:
    """(P, d) rest positions (m, the robot's frame) to draw ``robot_name``'s body from, or
    None when there is nothing to draw it from.

    A library robot is built (`robot_rest`). Any other robot (a spec, a mesh: no library
    rebuilds it) is read from its motion store ``data`` (a run's ``config["data"]``): the
    store's ``meta["body_rest_positions"]`` (written for user robots,
    `softsense.data.motion.dataset_meta`), else its candidates' rest positions (a sparse
    outline, all a store made before kept). None without a readable store."""
    from softsense.robots import ROBOTS

    if robot_name in ROBOTS:
        return robot_rest(robot_name)
    if data is None or not Path(data).is_dir():
        return None
    from softsense.data.store import open_dataset  # viz sits above data in the flow

    try:
        meta = open_dataset(data).meta
    except ValueError:  # not a store (any more): draw without the body
        return None
    for key in ("body_rest_positions", "candidate_rest_positions"):
        x = np.asarray(meta.get(key, []), np.float64)
        if x.ndim == 2 and len(x):
            return x
    return None


def _body_of(robot_name: str, body, data) -> np.ndarray | None:
    """``body`` as positions, else `body_positions` (robot_name, data)."""
    if body is not None:
        return np.asarray(body, np.float64)
    return body_positions(robot_name, data)


def _draw_body(ax, x: np.ndarray, size: float = 2.0) -> None:
    """The robot at rest as small grey dots; 3D gets depth shading (far = lighter)."""
    uv, depth = project(x)
    grey = 0.55 + 0.35 * depth  # grey level per particle in [0.55, 0.9]
    order = np.argsort(-depth, kind="stable")  # far first, near on top
    ax.scatter(
        uv[order, 0],
        uv[order, 1],
        s=size,
        c=np.repeat(grey[order, None], 3, axis=1),
        linewidths=0,
        rasterized=True,
    )
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def convergence_plot(records: Iterable, robot: str, tau: int, path: str | Path) -> Path:
    """Validation error per epoch (mean over seeds, log y), one line per method.

    Uses the runs of ``robot`` at budget ``tau`` plus the robot's ``full`` runs (any tau) as a
    dashed reference, like Fig. 3a of the paper. Runs of different length (the learned method's
    sparsifying phase ends when it ends) are averaged per epoch over the seeds that reached it;
    the band is +- one standard deviation over those seeds.

    Args:
        records: `softsense.experiments.stats.RunRecord` objects (any robots and taus).
    """
    from softsense.placement.methods import FULL, method_sort_key

    curves: dict[str, list[np.ndarray]] = defaultdict(list)
    for r in records:
        if r.robot != robot or not (r.tau == tau or r.method == FULL):
            continue
        val = r.curves.get("val_error")
        if val:
            curves[r.method].append(np.asarray(val, np.float64))
    fig = _figure(6.0, 4.0)
    ax = fig.add_subplot()
    for method in sorted(curves, key=method_sort_key):
        runs = curves[method]
        length = max(len(c) for c in runs)
        stack = np.full((len(runs), length), np.nan)
        for i, c in enumerate(runs):
            stack[i, : len(c)] = c
        count = np.sum(np.isfinite(stack), axis=0)
        mean = np.nanmean(stack, axis=0)
        epochs = np.arange(length)
        label = f"{method} (n={len(runs)})" + (" [all sensors]" if method == FULL else "")
        color = _method_color(method)
        ls = "--" if method == FULL else "-"
        ax.plot(epochs, mean, ls, color=color, label=label, lw=1.5)
        if len(runs) > 1:
            # Sample std per epoch over the seeds that reached it (0 where only one did).
            dev = np.where(np.isfinite(stack), stack - mean, 0.0)
            std = np.sqrt(np.sum(dev**2, axis=0) / np.maximum(count - 1, 1))
            # Keep the band's lower edge positive on the log axis.
            lo = np.maximum(mean - std, 0.1 * mean)
            ax.fill_between(epochs, lo, mean + std, color=color, alpha=0.15, linewidth=0)
    if curves:
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no validation curves", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("epoch")
    ax.set_ylabel("validation error (normalised MSE)")
    ax.set_title(f"{robot}, tau = {tau}")
    ax.grid(True, which="both", alpha=0.3)
    return _save(fig, path)


def theta_plot(
    theta: np.ndarray,
    path: str | Path,
    selected: Sequence[int] | None = None,
    title: str = "selection probabilities",
) -> Path:
    """Evolution of every candidate's selection probability (Fig. 3c of the paper).

    Args:
        theta: (epochs, N) probabilities in [0, 1].
        selected: candidate indices to highlight (the final placement); default: those whose
            last theta is >= 0.5.
    """
    theta = np.asarray(theta, np.float64)
    if theta.ndim == 1:
        theta = theta[None]
    epochs, n = theta.shape
    if selected is None:
        selected = np.flatnonzero(theta[-1] >= 0.5)
    sel = np.zeros(n, bool)
    sel[np.asarray(selected, np.int64)] = True
    fig = _figure(6.0, 4.0)
    ax = fig.add_subplot()
    x = np.arange(epochs)
    # Unselected in thin grey first, so the few selected lines stay visible on top.
    if np.any(~sel):
        ax.plot(x, theta[:, ~sel], color="0.6", lw=0.5, alpha=0.5)
    colors = _sensor_colors(int(sel.sum()))
    for k, i in enumerate(np.flatnonzero(sel)):
        ax.plot(x, theta[:, i], color=colors[k], lw=2.0, label=f"candidate {i}")
    if sel.sum() and sel.sum() <= 12:
        ax.legend(fontsize=7, loc="center right")
    ax.set_ylim(-0.03, 1.03)
    ax.set_xlabel("epoch")
    ax.set_ylabel(r"$\theta_i$")
    ax.set_title(f"{title} ({int(sel.sum())} of {n} selected)")
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


def _sensor_colors(k: int) -> list:
    from matplotlib import colormaps

    cmap = colormaps["tab10" if k <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(k)]


def placement_picture(
    robot_name: str,
    rest_positions: np.ndarray,
    path: str | Path,
    title: str = "",
    body: np.ndarray | None = None,
    data: str | Path | None = None,
) -> Path:
    """The robot at rest in grey with the chosen sensors as big coloured markers.

    Args:
        robot_name: the robot drawn as the body: a library robot
            (`softsense.robots.make_robot`), or a user robot read from its store ``data``.
        rest_positions: (tau, d) rest positions (m) of the selected sensors, in the robot's own
            frame (as `Placement.rest_positions` stores them).
        body: optional (P, d) positions to draw instead of the library robot (e.g. a custom
            shape or positions in another frame).
        data: the run's motion store (`body_positions`): where a user robot's body is read
            from. Without a body to draw, the sensors are drawn alone (the title says so).
    """
    x = _body_of(robot_name, body, data)
    s = np.asarray(rest_positions, np.float64)
    s = s.reshape(-1, s.shape[-1] if x is None else x.shape[1])
    fig = _figure(4.0, 4.0)
    ax = fig.add_subplot()
    if x is not None:
        _draw_body(ax, x)
    suv, _ = project(s)
    ax.scatter(
        suv[:, 0],
        suv[:, 1],
        s=120,
        c=_sensor_colors(len(s)),
        edgecolors="black",
        linewidths=1.2,
        zorder=3,
    )
    title = title or f"{robot_name}: {len(s)} sensors"
    ax.set_title(title + ("" if x is not None else " (body not found)"), fontsize=10)
    return _save(fig, path)


def contribution_map(
    robot_name: str,
    rest_positions: np.ndarray,
    contributions: Sequence[float],
    path: str | Path,
    title: str = "",
    reference: float | None = None,
    body: np.ndarray | None = None,
    data: str | Path | None = None,
) -> Path:
    """Sensors coloured by their contribution (Fig. 4 left of the paper, as a single map).

    Args:
        rest_positions: (tau, d) sensor rest positions (m, robot frame).
        contributions: (tau,) test error with that sensor alone switched off (higher = the
            sensor matters more), as in ``metrics.json``'s ``contributions``.
        reference: optional error with every sensor on; when given the colour is the increase
            over it, i.e. what the sensor adds.
        body: optional (P, d) positions drawn instead of the library robot.
        data: the run's motion store, where a user robot's body is read from (as in
            `placement_picture`).
    """
    x = _body_of(robot_name, body, data)
    s = np.asarray(rest_positions, np.float64)
    s = s.reshape(-1, s.shape[-1] if x is None else x.shape[1])
    c = np.asarray(contributions, np.float64).reshape(-1)
    if len(c) != len(s):
        raise ValueError(f"{len(c)} contributions for {len(s)} sensors")
    value = c - reference if reference is not None else c
    fig = _figure(4.8, 4.0)
    ax = fig.add_subplot()
    if x is not None:
        _draw_body(ax, x)
    suv, _ = project(s)
    sc = ax.scatter(
        suv[:, 0],
        suv[:, 1],
        s=160,
        c=value,
        cmap="viridis",
        edgecolors="black",
        linewidths=1.2,
        zorder=3,
    )
    for (u, v), val in zip(suv, value):
        ax.annotate(f"{val:.3g}", (u, v), xytext=(6, 6), textcoords="offset points", fontsize=7)
    label = (
        "error increase without this sensor"
        if reference is not None
        else ("test error without this sensor")
    )
    fig.colorbar(sc, ax=ax, shrink=0.8, label=label)
    title = title or f"{robot_name}: sensor contributions"
    ax.set_title(title + ("" if x is not None else " (body not found)"), fontsize=10)
    return _save(fig, path)


def latent_traversal_picture(
    npz_path: str | Path, path: str | Path, max_points: int = 2000
) -> Path:
    """Grid of decoded shapes: one row per latent dimension, one column per traversal value.

    Reads ``latent_traversal.npz`` (see `softsense.experiments.layout`): ``positions``
    (latent_dim, steps, N_t, d) m relative to the centre of mass, ``values`` (steps,),
    ``rest`` (N_t, d). Each panel shows the rest shape in light grey and the decoded particles
    coloured by their displacement from rest (brighter = further), on axes shared by the whole
    grid so the panels compare.

    Args:
        max_points: at most this many particles per panel (an even subsample), to keep big
            3D targets quick to draw.
    """
    with np.load(npz_path) as data:
        pos = np.asarray(data["positions"], np.float64)
        values = np.asarray(data["values"], np.float64) if "values" in data else None
        rest = np.asarray(data["rest"], np.float64) if "rest" in data else None
    if pos.ndim != 4:
        raise ValueError(f"positions must be (latent_dim, steps, N_t, d), got {pos.shape}")
    dims, steps, n, d = pos.shape
    if values is None or len(values) != steps:
        values = np.linspace(-1.0, 1.0, steps)
    keep = np.linspace(0, n - 1, min(n, max_points)).round().astype(np.int64)
    pos = pos[:, :, keep]
    rest = rest[keep] if rest is not None and len(rest) == n else None
    flat = pos.reshape(-1, d)
    uv_all, _ = project(flat if rest is None else np.concatenate([flat, rest]))
    lo, hi = uv_all.min(axis=0), uv_all.max(axis=0)
    pad = 0.05 * max(float(np.max(hi - lo)), 1e-6)
    disp = (
        np.linalg.norm(pos - rest[None, None], axis=-1)
        if rest is not None
        else np.zeros(pos.shape[:3])
    )
    vmax = max(float(disp.max()), 1e-12)
    rest_uv = project(rest)[0] if rest is not None else None
    panel = 1.6
    # Few targets would vanish as 1-pixel dots; dense 3D targets would merge into blobs.
    dot = 1.5 if len(keep) > 1000 else 6.0
    fig = _figure(panel * steps + 0.6, panel * dims)
    axes = fig.subplots(dims, steps, squeeze=False)
    for i in range(dims):
        for j in range(steps):
            ax = axes[i, j]
            if rest_uv is not None:
                ax.scatter(
                    rest_uv[:, 0], rest_uv[:, 1], s=dot, c="0.85", linewidths=0, rasterized=True
                )
            uv, _ = project(pos[i, j])
            sc = ax.scatter(
                uv[:, 0],
                uv[:, 1],
                s=dot,
                c=disp[i, j],
                cmap="plasma",
                vmin=0.0,
                vmax=vmax,
                linewidths=0,
                rasterized=True,
            )
            ax.set_xlim(lo[0] - pad, hi[0] + pad)
            ax.set_ylim(lo[1] - pad, hi[1] + pad)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(f"{values[j]:+.2g}", fontsize=8)
            if j == 0:
                ax.set_ylabel(f"z{i}", fontsize=8)
    fig.colorbar(sc, ax=axes, shrink=0.8, label="displacement from rest (m)")
    fig.suptitle("latent traversal (rows: latent dimension, columns: activation)", fontsize=9)
    return _save(fig, path)


def latent_trajectory_plot(latents: np.ndarray, path: str | Path, title: str = "") -> Path:
    """(K, latent) observer states along a rollout, projected on their first two principal
    components (a cyclic gait draws a loop)."""
    z = np.asarray(latents, np.float64)
    z = z - z.mean(axis=0)
    pcs = np.linalg.svd(z, full_matrices=False)[2][:2]
    xy = z @ pcs.T
    if xy.shape[1] == 1:
        xy = np.concatenate([xy, np.zeros_like(xy)], axis=1)
    fig = _figure(4.5, 4.0)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot(xy[:, 0], xy[:, 1], "-o", ms=2, lw=1, color="#3b6ea8")
    ax.plot(xy[0, 0], xy[0, 1], "o", color="#2a9d4b", label="start")
    ax.set_xlabel("latent PC 1")
    ax.set_ylabel("latent PC 2")
    ax.set_title(title or "observer latent trajectory", fontsize=10)
    ax.legend(fontsize=8)
    return _save(fig, path)


def curves_plot(
    series: dict[str, Sequence[float]], path: str | Path, xlabel: str, ylabel: str
) -> Path:
    """One line per named series (e.g. distance per optimisation iteration)."""
    fig = _figure(5.0, 3.5)
    ax = fig.add_subplot(1, 1, 1)
    for name, values in series.items():
        ax.plot(np.asarray(values, np.float64), label=name)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    return _save(fig, path)


def confusion_plot(
    confusion: Sequence[Sequence[int]], classes: Sequence[str], path: str | Path, title: str = ""
) -> Path:
    """A confusion matrix (rows: true class, columns: predicted) with counts (Fig. 3b)."""
    m = np.asarray(confusion, np.float64)
    fig = _figure(3.4, 3.2)
    ax = fig.add_subplot(1, 1, 1)
    ax.imshow(m / np.maximum(m.sum(axis=1, keepdims=True), 1), cmap="Blues", vmin=0, vmax=1)
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            ax.text(j, i, f"{int(m[i, j])}", ha="center", va="center", fontsize=8)
    ax.set_xticks(range(len(classes)), classes, fontsize=7, rotation=30)
    ax.set_yticks(range(len(classes)), classes, fontsize=7)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title, fontsize=9)
    return _save(fig, path)


def stiffness_scatter(
    truth: np.ndarray, predicted: np.ndarray, path: str | Path, title: str = ""
) -> Path:
    """Predicted against true log10 E of the test grasps (Fig. 3e)."""
    fig = _figure(3.4, 3.2)
    ax = fig.add_subplot(1, 1, 1)
    lo = float(min(np.min(truth), np.min(predicted)))
    hi = float(max(np.max(truth), np.max(predicted)))
    ax.plot([lo, hi], [lo, hi], color="#999999", lw=1)
    ax.scatter(truth, predicted, s=8, color="#3b6ea8")
    ax.set_xlabel("true log10 E (Pa)")
    ax.set_ylabel("predicted log10 E (Pa)")
    ax.set_title(title, fontsize=9)
    return _save(fig, path)
