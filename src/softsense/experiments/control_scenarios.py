"""The trained controllers of ``softsense control`` on the disturbance suite.

`evaluate_scenarios` runs the three controllers of a finished `run_control` -- the open-loop
sinusoids (played for any horizon by `actuation_from`), the closed loop and the blind one --
forward (no gradient) in every scenario of `softsense.control.scenarios` and every seed, and
measures for each walk:

- ``distance_m``: how far the robot's centre of mass (its own particles 0..P-1, so a payload
  does not count) moved towards +x, from the start to the end of the walk;
- ``fell``: the one fall rule, `softsense.control.falls.fell` (the body tilted more than
  80 degrees from upright at some control step, `softsense.control.falls.tilt_degrees`);
- ``status``: ``"ok"``, or ``"non-finite at step N"`` / ``"left the domain at step N"`` when
  the simulator stopped (`softsense.sim.SimulationError`) or a recorded state is not finite;
  such a walk has no distance and no fall verdict, and the evaluation goes on;
- ``hit_wall``: the robot came within two grid cells of a side wall of the domain (a distance
  cut short there is not the controller's).

It writes ``OUT/scenarios.json`` (settings, every configuration, every walk),
``OUT/scenarios.md`` (a table: scenario x controller, mean distance in cm and falls) and
``OUT/scenarios/NAME.gif``, the closed-loop walk of each scenario's first seed (every k-th
control step, at most `GIF_FRAMES` frames). `scenarios_of_run` does all of it for a run
folder.

Importing this module imports neither torch nor Warp (the CLI lists the suite from here).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..control.falls import FALL_TILT_DEG, fell, tilt_degrees
from ..control.scenarios import (
    SCENARIOS,
    Scenario,
    build,
    parse_names,
    scenario_names,
    select,
    training_scenarios,
)

__all__ = [
    "CONTROLLERS",
    "FALL_TILT_DEG",
    "SCENARIOS",
    "Controllers",
    "evaluate_scenarios",
    "fell",
    "parse_names",
    "scenario_names",
    "scenarios_of_run",
    "select",
    "tilt_degrees",
    "training_scenarios",
]

#: The controllers in table order, as named in ``control.json``.
CONTROLLERS = ("open_loop", "closed_loop", "blind")
#: The most frames of a scenario's GIF.
GIF_FRAMES = 40


@dataclass
class Controllers:
    """The three trained controllers of a `run_control` run and how they are run.

    ``open_loop``: (G, K + 1) sinusoid weights (`softsense.control.actuation_from`) at the
    robot's ``frequency`` (Hz); ``closed_loop`` / ``blind``: `LatentController` s;
    ``interval``: control interval (steps); ``hold``: the closed loops' hold."""

    open_loop: np.ndarray
    frequency: float
    closed_loop: object
    blind: object
    interval: int
    hold: str

    def save(self, path: str | Path, settings: dict) -> None:
        """Write them to ``path`` (a torch file) with the run's ``settings``."""
        import torch

        def net(c) -> dict:
            return {"state": c.state_dict(), "blind": bool(c.blind)}

        torch.save(
            {
                "open_loop": torch.from_numpy(np.asarray(self.open_loop, np.float64)),
                "frequency": float(self.frequency),
                "closed_loop": net(self.closed_loop),
                "blind": net(self.blind),
                "interval": int(self.interval),
                "hold": self.hold,
                "settings": settings,
            },
            path,
        )

    @staticmethod
    def load(path: str | Path) -> tuple[Controllers, dict]:
        """The controllers in ``path`` and the settings saved with them."""
        import torch

        from ..control import LatentController

        data = torch.load(path, weights_only=True)

        def net(d: dict):
            state = d["state"]
            hidden, latent = state["net.0.weight"].shape
            c = LatentController(latent, state["net.2.weight"].shape[0], hidden, d["blind"])
            c = c.to(state["net.0.weight"].dtype)
            c.load_state_dict(state)
            return c.requires_grad_(False)

        ctrls = Controllers(
            data["open_loop"].numpy(),
            data["frequency"],
            net(data["closed_loop"]),
            net(data["blind"]),
            data["interval"],
            data["hold"],
        )
        return ctrls, data["settings"]


def _walk(robot, scene, name, ctrls: Controllers, observer, sensors):
    """One forward walk of controller ``name`` in ``scene``: (metrics dict, trace), the trace a
    list of (step, x (P_all, d)) at the start of every control interval and at the end."""
    import torch

    from ..control import actuation_from, closed_loop_rollout, open_loop_rollout
    from ..sim import SimulationError
    from ..sim.adjoint import CheckpointedRollout
    from ..sim.errors import NonFiniteStateError

    model, state, steps, disturbance = scene
    trace = []

    def record(step, x, _v) -> None:
        trace.append((int(step), x.detach().cpu().numpy().copy()))

    engine = CheckpointedRollout(model)  # no backward: one engine serves every interval
    status = "ok"
    try:
        with torch.no_grad():
            if name == "open_loop":
                act, _ = actuation_from(ctrls.open_loop, steps, model.dt, ctrls.frequency)
                open_loop_rollout(model, state, act, ctrls.interval, disturbance, record, engine)
            else:
                ctrl = ctrls.closed_loop if name == "closed_loop" else ctrls.blind
                engines = [engine] * len(range(0, steps, ctrls.interval))
                closed_loop_rollout(
                    model, state, observer, ctrl, sensors, steps, ctrls.interval, engines,
                    hold=ctrls.hold, disturbance=disturbance, on_interval=record,
                )  # fmt: skip
    except SimulationError as e:
        why = "non-finite" if isinstance(e, NonFiniteStateError) else "left the domain"
        status = f"{why} at step {e.step}"
    return _metrics(robot, model, trace, status), trace


def _metrics(robot, model, trace, status: str) -> dict:
    P = robot.num_particles
    mass = model.mass.numpy().astype(np.float64)[:P]
    w = mass / mass.sum()
    bad = next((s for s, x in trace if not np.all(np.isfinite(x))), None)
    if status == "ok" and bad is not None:
        status = f"non-finite at step {bad}"
    out = {"status": status, "distance_m": None, "fell": None, "hit_wall": None}
    out.update(min_height_ratio=None, max_tilt_deg=None, steps=trace[-1][0] if trace else 0)
    good = [(s, x[:P].astype(np.float64)) for s, x in trace if np.all(np.isfinite(x))]
    if not good:
        return out
    x0 = good[0][1]
    h0 = float(w @ x0[:, 1]) - model.ground_height
    ratio = min((float(w @ x[:, 1]) - model.ground_height) / h0 for _, x in good)
    tilt = max(tilt_degrees(x0, x, mass) for _, x in good)
    margin = (model.bound + 2) * model.dx
    wall = any(
        x[:, 0].min() < margin or x[:, 0].max() > model.domain_size - margin for _, x in good
    )
    out.update(min_height_ratio=ratio, max_tilt_deg=tilt, hit_wall=bool(wall))
    if status == "ok":
        out.update(distance_m=float(w @ good[-1][1][:, 0] - w @ x0[:, 0]), fell=fell(tilt))
    return out


def _gif(path: Path, model, trace, robot, sensors, interval: int) -> None:
    from ..viz.frames import label_colors, render_frame, view_box, write_video

    P = robot.num_particles
    colors = label_colors(model.group.numpy())
    colors[P:] = (70, 60, 60)  # a payload, darker than the robot's passive grey
    k = max(1, math.ceil(len(trace) / GIF_FRAMES))
    shown = trace[::k]
    x0 = shown[0][1]
    lo, edge = view_box(x0, margin=0.6)
    lo[1] = model.ground_height - 0.08 * edge
    offset = float(lo[0] - x0[:, 0].mean())
    frames = [
        render_frame(
            x,
            colors,
            (np.array([x[:, 0].mean() + offset, lo[1]]), edge),
            size=192,
            ground=model.ground_height,
            markers=sensors,
        )  # fmt: skip
        for _, x in shown
        if np.all(np.isfinite(x))
    ]
    fps = max(1, round(1.0 / (k * interval * model.dt)))  # real time
    write_video(path, frames, fps=fps)


def evaluate_scenarios(
    robot,
    observer,
    sensors: np.ndarray,
    controllers: Controllers,
    scenarios: Sequence[Scenario],
    out: str | Path,
    seeds: Sequence[int] = (0,),
    seconds: float = 0.5,
    precision: str = "float32",
    gifs: bool = True,
    progress: bool = True,
) -> dict:
    """Walk every controller in every scenario and seed; writes ``OUT/scenarios.json``,
    ``OUT/scenarios.md`` and ``OUT/scenarios/NAME.gif``; returns the JSON's content.

    ``robot``: the library `Robot` the controllers were trained on; ``observer``: the frozen
    `DeployedObserver` (latent output) the closed loops read; ``sensors`` (tau,): its
    particle indices; ``seeds``: each scenario is realised with each (one configuration only
    for a scenario with nothing random); ``seconds``: the trained horizon (s), that of every
    scenario without its own. Walks run forward under ``torch.no_grad``."""
    from tqdm import tqdm

    out = Path(out)
    (out / "scenarios").mkdir(parents=True, exist_ok=True)
    sensors = np.asarray(sensors, np.int64)
    plans = []
    for sc in scenarios:
        realised = list(dict.fromkeys(sc.realise(s, seconds) for s in seeds))
        plans.append((sc, realised))
    total = sum(len(r) for _, r in plans) * len(CONTROLLERS)
    bar = tqdm(total=total, desc="scenarios", unit="walk", disable=not progress)
    rows = []
    for sc, realised in plans:
        walks = {name: [] for name in CONTROLLERS}
        for i, r in enumerate(realised):
            scene = build(robot, r, precision)
            for name in CONTROLLERS:
                bar.set_postfix_str(f"{sc.name} {name}")
                metrics, trace = _walk(robot, scene, name, controllers, observer, sensors)
                walks[name].append(metrics)
                if gifs and i == 0 and name == "closed_loop" and trace:
                    _gif(out / "scenarios" / f"{sc.name}.gif", scene[0], trace, robot,
                         sensors, controllers.interval)  # fmt: skip
                bar.update(1)
        rows.append(
            {
                "name": sc.name,
                "description": sc.description,
                "configurations": [asdict(r) for r in realised],
                "walks": walks,
                "summary": {name: _summary(walks[name]) for name in CONTROLLERS},
            }
        )
    bar.close()
    result = {
        "robot": robot.name,
        "seeds": [int(s) for s in seeds],
        "trained_seconds": seconds,
        "control_interval_steps": controllers.interval,
        "hold": controllers.hold,
        "fall_rule": {"max_tilt_deg_above": FALL_TILT_DEG},
        "distance": "centre of mass of the robot's own particles, towards +x (m)",
        "scenarios": rows,
        "suite_mean_distance_m": _suite_means(rows),
    }
    (out / "scenarios.json").write_text(json.dumps(result, indent=2))
    (out / "scenarios.md").write_text(scenarios_markdown(result))
    return result


def _summary(walks: list[dict]) -> dict:
    """Mean / std of the distance over the finished walks, falls and stopped walks."""
    d = [w["distance_m"] for w in walks if w["distance_m"] is not None]
    return {
        "walks": len(walks),
        "mean_distance_m": float(np.mean(d)) if d else None,
        "std_distance_m": float(np.std(d)) if len(d) > 1 else None,
        "falls": sum(bool(w["fell"]) for w in walks),
        "stopped": sum(w["status"] != "ok" for w in walks),
        "hit_wall": sum(bool(w["hit_wall"]) for w in walks),
    }


def _suite_means(rows: list[dict]) -> dict:
    """Per controller: the mean over scenarios of the per-scenario mean distance (None when a
    scenario has no finished walk of it)."""
    out = {}
    for name in CONTROLLERS:
        means = [r["summary"][name]["mean_distance_m"] for r in rows]
        out[name] = None if not means or None in means else float(np.mean(means))
    return out


def _cell(s: dict) -> str:
    if s["mean_distance_m"] is None:
        return f"stopped ({s['stopped']}/{s['walks']})"
    text = f"{100 * s['mean_distance_m']:.2f}"
    if s["std_distance_m"] is not None:
        text += f" ± {100 * s['std_distance_m']:.2f}"
    text += f" cm, fell {s['falls']}/{s['walks']}"
    if s["stopped"]:
        text += f", stopped {s['stopped']}"
    if s["hit_wall"]:
        text += ", hit the wall"
    return text


def scenarios_markdown(result: dict) -> str:
    """The table of `evaluate_scenarios`' result: scenario x controller."""
    names = [n.replace("_", " ") for n in CONTROLLERS]
    lines = [
        f"# Disturbance suite: {result['robot']}",
        "",
        f"Distance walked by the robot's centre of mass towards +x (mean ± std over the "
        f"configurations of seeds {result['seeds']}; one configuration where nothing is "
        f"random) and falls (the body tilted over {FALL_TILT_DEG:g} degrees from upright at "
        "some control step).",
        "",
        "| scenario | " + " | ".join(names) + " |",
        "| --- |" + " --- |" * len(names),
    ]
    for r in result["scenarios"]:
        cells = [_cell(r["summary"][n]) for n in CONTROLLERS]
        lines.append(f"| {r['name']} | " + " | ".join(cells) + " |")
    means = result["suite_mean_distance_m"]
    cells = ["—" if means[n] is None else f"{100 * means[n]:.2f} cm" for n in CONTROLLERS]
    lines.append("| **mean over the suite** | " + " | ".join(cells) + " |")
    lines += ["", *(f"- `{r['name']}`: {r['description']}" for r in result["scenarios"]), ""]
    return "\n".join(lines)


def scenarios_of_run(
    out: str | Path,
    names: list[str] | str = "all",
    seeds: Sequence[int] = (0,),
    progress: bool = True,
) -> dict:
    """`evaluate_scenarios` for the finished `run_control` run in folder ``out``: its robot,
    observer (``OUT/observer``), sensors and controllers (``OUT/controllers.pt``)."""
    from ..robots import make_robot
    from .run_model import load_run_model

    out = Path(out)
    summary = json.loads((out / "control.json").read_text())
    robot = make_robot(summary["robot"])
    scenarios = select(names, robot.dim)
    controllers, _ = Controllers.load(out / "controllers.pt")
    observer = load_run_model(out / "observer").observer(("latent",))
    return evaluate_scenarios(
        robot, observer, np.asarray(summary["sensor_particles"]), controllers, scenarios, out,
        seeds, summary["simulated_s"], progress=progress,
    )  # fmt: skip
