"""``softsense control ROBOT --budget TAU``: the whole closed-loop experiment of Section VI.

An application, so it lives with the experiments: it generates data, trains an observer
(`train_run`) and draws pictures; `softsense.control` holds only the controllers and their
optimisation.

1. the robot's motion dataset (``quick`` profile by default; generated or reused);
2. a proprioception run with the learned placement of ``TAU`` sensors (``budget``;
   `train_run`; reused if finished) -- its frozen encoder is the observer;
3. three controllers optimised for the distance walked in ``seconds`` with the same number of
   gradient iterations (the closed-loop ones backpropagate through at most ``truncate``
   control intervals, see `optimise_closed_loop`): the open-loop sinusoid controller; the
   closed loop (latent -> MLP, which sets a line segment of actuation per control interval
   with the default ``hold="line"``), started from an imitation of that open-loop gait (`imitate`,
   fitted on latents with ``imitation_noise`` Gaussian noise so the controller is smooth
   around the gait); and the blind one (constant input -> MLP) from scratch;
4. ``OUT/control.json`` (distances per iteration, settings), ``OUT/closed_loop.gif`` (the
   closed-loop walk, sensors marked), ``OUT/latent.png`` (the latent trajectory, first two
   principal components: a cyclic gait draws a loop) and ``OUT/distance.png``;
5. ``OUT/controllers.pt``: the three controllers kept (`Controllers`, with the settings that
   made them), which the disturbance suite (`softsense.experiments.control_scenarios`)
   evaluates; with ``reuse_controllers=True`` a run whose folder holds them for the same
   settings returns its ``control.json`` without optimising again.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..control.closed_loop import imitate, optimise_closed_loop, optimise_open_loop
from ..control.randomised import (
    TrainingScenes,
    optimise_closed_loop_randomised,
    optimise_open_loop_randomised,
)
from ..control.scenarios import select, training_scenarios
from ..data import generate, open_dataset
from ..robots import make_robot
from .config import RunConfig
from .control_scenarios import Controllers
from .layout import is_done
from .run_model import load_run_model
from .train import train_run

#: tau of ``softsense control`` (``--budget``) and of `run_control`.
DEFAULT_BUDGET = 20


def run_control(
    robot_name: str = "biped2d",
    budget: int = DEFAULT_BUDGET,
    out: str | Path = "control-output",
    seconds: float = 0.5,
    iterations: int = 30,
    interval_s: float = 0.03,
    lr: float = 0.01,
    data: str | None = None,
    workers: int | None = None,
    seed: int = 0,
    progress: bool = True,
    profile: str = "quick",
    truncate: int | None = 4,
    imitation_noise: float = 0.2,
    hold: str = "line",
    sensors: int | None = None,
    reuse_controllers: bool = False,
    train_scenarios: list[str] | str | None = None,
    train_draws: int | None = None,
) -> dict:
    """Run the experiment into ``out``; returns the summary written to ``control.json``.

    ``budget``: tau, the number of sensors the observer reads (``sensors`` is its old name,
    still accepted; ``control.json`` keeps the key ``"sensors"``). ``reuse_controllers``: when
    ``out`` holds ``controllers.pt`` and ``control.json`` made with these settings, return
    that summary instead of optimising the controllers again.

    ``train_scenarios``: train all three controllers by domain randomisation on these
    scenarios of the disturbance suite (names or ``"all"``: every training scenario for the
    robot, `softsense.control.scenarios.training_scenarios`; None: on the training scene
    only, as before); ``train_draws``: K, the realisations per iteration (None: one of each
    scenario). Each controller gets a fresh `TrainingScenes` of the run's ``seed``, so all
    three are trained on the same draws (`softsense.control.randomised`). A clamped robot
    and a bad name or K are one-line ValueErrors before any work.
    """
    if sensors is not None:
        if budget not in (DEFAULT_BUDGET, sensors):
            raise ValueError(f"budget={budget} and sensors={sensors} differ; pass budget only")
        budget = sensors
    key = {
        "robot": robot_name, "budget": budget, "seconds": seconds, "iterations": iterations,
        "interval_s": interval_s, "lr": lr, "data": data, "seed": seed, "profile": profile,
        "truncate": truncate, "imitation_noise": imitation_noise, "hold": hold,
    }  # fmt: skip
    robot = make_robot(robot_name)
    if robot.clamped.any():
        raise ValueError(
            f"{robot_name} is fixed to the ground; closed-loop walking needs a legged robot"
        )
    training = None
    if train_scenarios is not None:
        training = [s.name for s in training_scenarios(train_scenarios, robot.dim)]
        if train_draws is not None and train_draws < 1:
            raise ValueError(f"train_draws must be >= 1 per iteration, got {train_draws}")
        train_draws = train_draws or len(training)  # default: each scenario once an iteration
        # Only a randomised run's key names them: an undisturbed run's key is unchanged.
        key.update(train_scenarios=training, train_draws=train_draws)
    elif train_draws is not None:
        raise ValueError("train_draws needs train_scenarios (the scenarios to draw from)")
    if reuse_controllers and (done := finished_controllers(out, key)) is not None:
        return done
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = data or str(out / "data" / f"{robot_name}-motion-{profile}.zarr")
    generate("motion", data, profile=profile, robot=robot_name, workers=workers, progress=progress)
    run_dir = out / "observer"
    cfg = RunConfig(robot=robot_name, method="learned", budget=budget, seed=seed, data=data)
    if not is_done(run_dir):
        # As in a grid: an unreadable checkpoint is set aside (with a warning) and retrained.
        train_run(cfg, run_dir, progress=progress, bad_checkpoint="retrain")
    run = load_run_model(run_dir)  # placement.json checked against the network's
    observer, placement = run.observer(("latent",)), run.placement
    candidates = np.asarray(open_dataset(data).meta["candidates"], np.int64)
    particles = candidates[placement.indices]  # the sensors' particle indices
    model, state = robot.finalize()
    steps = int(round(seconds / model.dt))
    interval = max(1, int(round(interval_s / model.dt)))
    results = {}
    bar = tqdm(total=iterations, desc="open-loop controller", unit="it", disable=not progress)
    t0 = time.perf_counter()

    def scenes():  # a fresh deck of the run's seed: every controller gets the same draws
        return TrainingScenes(robot, select(training, robot.dim), train_draws, seed, seconds)

    if training is None:
        res = optimise_open_loop(
            robot, model, state, steps, iterations, seed=seed, progress=_shown(bar)
        )
    else:
        res = optimise_open_loop_randomised(
            robot, scenes(), interval, iterations, seed=seed, progress=_shown(bar)
        )
    bar.close()
    results["open_loop"] = (res, time.perf_counter() - t0)
    # The closed loop starts from the open-loop gait, imitated from the observer's latents
    # (see `imitate`), then learns through the simulator; the blind one from scratch.
    t0 = time.perf_counter()
    start, fit_rms = imitate(
        model, state, observer, particles, res.actuation, interval, seed=seed,
        input_noise=imitation_noise, hold=hold,
    )  # fmt: skip
    imitation_s = time.perf_counter() - t0
    for name, blind in (("closed_loop", False), ("blind", True)):
        bar = tqdm(total=iterations, desc=f"{name} controller", unit="it", disable=not progress)
        t0 = time.perf_counter()
        shown = _shown(bar)
        if training is None:
            res = optimise_closed_loop(
                model, state, observer, particles, steps, interval, iterations, lr, blind,
                seed, progress=shown, controller=None if blind else start, truncate=truncate,
                hold=hold,
            )  # fmt: skip
        else:
            res = optimise_closed_loop_randomised(
                scenes(), observer, particles, interval, iterations, lr, blind, seed,
                progress=shown, controller=None if blind else start, truncate=truncate,
                hold=hold,
            )  # fmt: skip
        bar.close()
        results[name] = (res, time.perf_counter() - t0 + (0 if blind else imitation_s))
    summary = {
        "robot": robot_name,
        "sensors": budget,
        "sensor_particles": particles.tolist(),
        "simulated_s": steps * model.dt,
        "control_interval_s": interval * model.dt,
        "iterations": iterations,
        "observer_run": str(run_dir),
        "observer_config": asdict(cfg),
        "closed_loop_start": "imitation of the optimised open-loop gait from the latents",
        "truncate_intervals": truncate,
        "imitation_input_noise": imitation_noise,
        "hold": hold,
        "imitation_rms_actuation": fit_rms,
        "controllers": {
            name: {
                "final_distance_m": r.distance[-1],
                "distance_per_iteration_m": r.distance[:-1],
                "wall_s": wall,
                "settings": r.settings,
                # Domain randomisation only: per iteration, each draw's scenario and distance.
                **({"draws": r.draws} if r.draws else {}),
            }
            for name, (r, wall) in results.items()
        },
        **({"train_scenarios": training, "train_draws": train_draws} if training else {}),
    }
    (out / "control.json").write_text(json.dumps(summary, indent=2))
    closed = results["closed_loop"][0]
    _pictures(robot, model, state, closed, results, particles, out)
    trained = Controllers(
        results["open_loop"][0].weights, robot.frequency, closed.controller,
        results["blind"][0].controller, interval, hold,
    )  # fmt: skip
    trained.save(out / "controllers.pt", key)  # last: its presence marks a finished run
    return summary


def _shown(bar):
    """A progress callback: one tick of ``bar`` per iteration, the distance (cm) beside it."""
    return lambda d: (bar.update(1), bar.set_postfix(cm=f"{100 * d:.1f}"))


def finished_controllers(out: str | Path, key: dict) -> dict | None:
    """The ``control.json`` summary of the run in ``out`` when it finished (its
    ``controllers.pt`` written) with the settings ``key``, else None."""
    out = Path(out)
    if not ((out / "controllers.pt").is_file() and (out / "control.json").is_file()):
        return None
    _, settings = Controllers.load(out / "controllers.pt")
    if settings != key:
        return None
    return json.loads((out / "control.json").read_text())


def _pictures(robot, model, state, closed, results, particles, out: Path) -> None:
    from ..sim import as_actuation
    from ..viz.frames import label_colors, view_box, write_video
    from ..viz.plots import curves_plot, latent_trajectory_plot
    from ..viz.record import record_rollout

    x0 = state.x.numpy()
    lo, edge = view_box(x0, margin=0.6)
    lo[1] = model.ground_height - 0.08 * edge
    rec = record_rollout(
        model, state, as_actuation(model, closed.actuation), label_colors(robot.group),
        (lo, edge), markers=particles, desc="recording the closed-loop walk", follow=True,
    )  # fmt: skip
    write_video(out / "closed_loop.gif", rec.frames)
    latent_trajectory_plot(
        closed.latents, out / "latent.png", "observer latent along the closed-loop walk"
    )
    curves_plot(
        {
            name.replace("_", " "): 100 * np.asarray(r.distance[:-1])
            for name, (r, _) in results.items()
        },
        out / "distance.png",
        "iteration",
        "distance walked (cm)",
    )
