"""Domain randomisation: controllers optimised for the mean walk over disturbed scenes.

`TrainingScenes` draws, for every iteration of an optimisation, K realised scenarios of the
disturbance suite (`softsense.control.scenarios`) from one seeded stream, and builds each one's
scene (its own model and state: friction, gravity and a payload differ). The objective of an
iteration is the mean distance walked over its K scenes; its gradient is the mean of the
per-scene gradients, each taken through its own simulation (`walk_and_gradient` for the
closed loop, `open_loop_walk_and_gradient` for the sinusoids). The search is the
undisturbed one's, backtracking Adam (`BacktrackingAdam`), on that mean.

How an iteration's K scenarios are chosen: the training scenarios are dealt from a seeded
deck -- a fresh random permutation of the n scenarios whenever the last one has been dealt --
and each is realised with a seed drawn from the same stream (only a push has random parts,
its time and size). So with K = n (the default) every iteration walks every scenario once and
only the pushes' times and sizes change from one iteration to the next; backtracking then
compares nearly the same objective between iterations. With K < n the iterations see
different scenarios: the kept controller is the best mean on *its* draw (a noisier choice).
The stream is ``numpy.random.default_rng((seed, DRAW_STREAM))``: the same seed gives the same
draws, so the closed loop, the blind controller and the sinusoids of one run are trained on
the same scenes when each gets a fresh `TrainingScenes` of that seed.

Pushes: the closed loop applies a push at the start of the control interval that holds its
step (`closed_loop_rollout`); the sinusoids' training applies it at the same step (the
rollout is split there, `pushed_loss_and_gradient`), as their evaluation does.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch.nn.utils import vector_to_parameters

from ..sim.adjoint import CheckpointedRollout
from .closed_loop import (
    ClosedLoopResult,
    LatentController,
    closed_loop_rollout,
    controller_search,
)
from .open_loop import (
    BASIS,
    BacktrackingAdam,
    Task,
    actuation_from,
    adam_moments,
    pushed_loss_and_gradient,
)
from .scenarios import SCENARIOS, Disturbance, Realised, Scenario, build, disturbance_of

#: The second seed word of the generator `TrainingScenes` draws from, ``(seed, DRAW_STREAM)``.
DRAW_STREAM = 20


@dataclass
class Scene:
    """One realised scenario, built: ``model`` and ``state`` (particles 0..``particles``-1
    are the robot's, a payload's follow), ``steps`` of the walk, the push ``disturbance`` (or
    None), ``x0`` the robot's centre of mass x at rest (m) and ``key``, the configuration
    without its push (scenes that share it share a model)."""

    realised: Realised
    model: object
    state: object
    steps: int
    disturbance: Disturbance | None
    particles: int
    x0: float
    key: Realised


class TrainingScenes:
    """K realised scenes per iteration from ``scenarios`` (see the module docstring).

    ``robot``: the library `Robot` trained; ``draws``: K (None: ``len(scenarios)``, every
    scenario once per iteration); ``seed``: the stream's seed; ``seconds``: the horizon of
    every scenario without its own (s); ``precision``, ``res``: as in `build`. Attributes:
    ``names`` (the scenarios), ``draws``, ``history`` (per `draw` call, the realised
    configurations dealt). Models are built once per configuration (a push changes no model)."""

    def __init__(
        self,
        robot,
        scenarios: Sequence[Scenario],
        draws: int | None = None,
        seed: int = 0,
        seconds: float = 0.5,
        precision: str = "float32",
        res: int | None = None,
    ) -> None:
        if not scenarios:
            raise ValueError("domain randomisation needs at least one training scenario")
        self.robot, self.scenarios = robot, list(scenarios)
        self.names = [s.name for s in self.scenarios]
        self.draws = len(self.scenarios) if draws is None else int(draws)
        if self.draws < 1:
            raise ValueError(f"train draws must be >= 1 per iteration, got {self.draws}")
        self.seed, self.seconds = int(seed), float(seconds)
        self.precision, self.res = precision, res
        self.history: list[list[Realised]] = []
        self._rng = np.random.default_rng([self.seed, DRAW_STREAM])
        self._deck: list[int] = []
        self._built: dict[Realised, tuple] = {}

    def draw(self) -> list[Scene]:
        """The next iteration's K scenes (dealt from the seeded deck, each realised with a
        seed from the same stream)."""
        out = []
        for _ in range(self.draws):
            if not self._deck:
                self._deck = [int(i) for i in self._rng.permutation(len(self.scenarios))]
            scenario = self.scenarios[self._deck.pop(0)]
            out.append(self.scene(scenario.realise(int(self._rng.integers(2**31)), self.seconds)))
        self.history.append([s.realised for s in out])
        return out

    def nominal(self) -> Scene:
        """The training scene itself (`nominal` at this horizon): what the kept controller's
        recorded walk and the imitation use."""
        return self.scene(SCENARIOS["nominal"].realise(0, self.seconds))

    def scene(self, realised: Realised) -> Scene:
        """The built `Scene` of ``realised`` (its model shared with every configuration that
        differs from it only in the push)."""
        key = replace(realised, seed=None, push=None)
        if key not in self._built:
            model, state, steps, _ = build(self.robot, key, self.precision, self.res)
            P = self.robot.num_particles
            x0 = float(_com_x(model, torch.from_numpy(state.x.numpy()).double(), P))
            self._built[key] = (model, state, steps, x0)
        model, state, steps, x0 = self._built[key]
        dist = disturbance_of(realised, model.dt, self.robot.dim)
        return Scene(realised, model, state, steps, dist, self.robot.num_particles, x0, key)


def _com_x(model, x: torch.Tensor, particles: int) -> torch.Tensor:
    """The centre of mass x (m) of particles 0..particles-1 (the robot's) of positions x."""
    mass = torch.from_numpy(model.mass.numpy()).double()[:particles]
    return (mass * x[:particles, 0]).sum() / mass.sum()


@dataclass
class WalkGradient:
    """One iteration's objective: ``distance`` the mean over the scenes (m); ``grad`` (n,)
    the gradient of the loss the search minimises, minus that mean, with respect to the
    flattened controller weights (float64: the mean of the per-scene gradients of minus the
    distance); ``per_scene`` (K,) the distances (m); ``walks`` per scene the (latents
    (intervals, latent), actuation (steps, G)) of its rollout."""

    distance: float
    grad: np.ndarray
    per_scene: list[float]
    walks: list = field(default_factory=list)


def walk_and_gradient(
    controller: LatentController,
    scenes: Sequence[Scene],
    observer,
    sensors: np.ndarray,
    interval: int,
    engines: Callable[[Scene], list] | None = None,
    average: bool = False,
    truncate: int | None = None,
    hold: str = "step",
) -> WalkGradient:
    """The closed loop's mean distance over ``scenes`` and its gradient: each scene's walk
    (`closed_loop_rollout` with the scene's push), ``(-distance_k / K).backward()`` summed
    into the controller's ``.grad`` (cleared first). ``engines(scene)``: the per-interval
    `CheckpointedRollout` s of a scene's model (None: fresh ones)."""
    params = list(controller.parameters())
    for p in params:
        p.grad = None
    K = len(scenes)
    per_scene, walks = [], []
    for sc in scenes:
        n = len(range(0, sc.steps, interval))
        eng = (
            engines(sc)
            if engines is not None
            else [CheckpointedRollout(sc.model) for _ in range(n)]
        )
        x, z, act = closed_loop_rollout(
            sc.model, sc.state, observer, controller, sensors, sc.steps, interval, eng,
            average, truncate, hold, disturbance=sc.disturbance,
        )  # fmt: skip
        walked = _com_x(sc.model, x, sc.particles) - sc.x0
        (-walked / K).backward()
        per_scene.append(float(walked.detach()))
        walks.append((z.detach().numpy(), act.detach().numpy()))
    grad = torch.cat([p.grad.flatten() for p in params]).double().numpy()
    return WalkGradient(sum(per_scene) / K, grad, per_scene, walks)


def _records(history: list[list[Realised]], per_scene: list[list[float]]) -> list[list[dict]]:
    """Per iteration, per draw: the scenario's name, its seed (None: nothing random) and the
    distance walked (m), for ``control.json``."""
    return [
        [{"name": r.name, "seed": r.seed, "distance_m": d} for r, d in zip(rs, ds)]
        for rs, ds in zip(history, per_scene)
    ]


def optimise_closed_loop_randomised(
    scenes: TrainingScenes,
    observer,
    sensors: np.ndarray,
    interval: int,
    iterations: int = 30,
    lr: float = 0.01,
    blind: bool = False,
    seed: int = 0,
    progress=None,
    controller: LatentController | None = None,
    average: bool = False,
    truncate: int | None = None,
    hold: str = "step",
) -> ClosedLoopResult:
    """`optimise_closed_loop` on the mean distance over each iteration's draws of
    ``scenes`` (a fresh `TrainingScenes`: its draws start here). Same search, same fresh
    seeded controller or ``controller``; ``distance`` holds each iteration's mean and then the
    kept controller's (the best mean evaluated, on its own draw); ``latents`` / ``actuation``
    are the kept controller's walk in the nominal training scene; ``draws`` the per-iteration
    scenario names, seeds and distances. With one draw of ``nominal`` per iteration the
    result is `optimise_closed_loop`'s on the training scene, bit for bit."""
    nominal = scenes.nominal()
    controller, params, dtype, search = controller_search(
        observer, sensors, nominal.model.dim, nominal.model.num_groups, hold, blind, seed, lr,
        controller,
    )  # fmt: skip
    cache: dict[Realised, list] = {}

    def engines(sc: Scene) -> list:
        if sc.key not in cache:
            cache[sc.key] = [CheckpointedRollout(sc.model) for _ in range(0, sc.steps, interval)]
        return cache[sc.key]

    distance, per_scene = [], []
    for _ in range(iterations):
        w = search.weights
        vector_to_parameters(torch.from_numpy(w).to(dtype), params)
        step = walk_and_gradient(
            controller, scenes.draw(), observer, sensors, interval, engines, average,
            truncate, hold,
        )  # fmt: skip
        search.update(-step.distance, w, adam_moments(search.moments, step.grad))
        distance.append(step.distance)
        per_scene.append(step.per_scene)
        if progress is not None:
            progress(distance[-1])
    vector_to_parameters(torch.from_numpy(search.best[1]).to(dtype), params)
    distance.append(-search.best[0])
    with torch.no_grad():  # the kept controller's walk in the training scene, for pictures
        _, z, act = closed_loop_rollout(
            nominal.model, nominal.state, observer, controller, sensors, nominal.steps,
            interval, engines(nominal), average, truncate, hold,
        )  # fmt: skip
    return ClosedLoopResult(
        distance,
        z.numpy(),
        act.numpy(),
        controller=controller,
        settings={
            "lr": lr,
            "interval": interval,
            "steps": nominal.steps,
            "blind": blind,
            "seed": seed,
            "average": average,
            "truncate": truncate,
            "hold": hold,
            "search": "backtracking Adam",
            **_settings(scenes),
        },  # fmt: skip
        draws=_records(scenes.history, per_scene),
    )


def _settings(scenes: TrainingScenes) -> dict:
    return {
        "train_scenarios": scenes.names,
        "train_draws": scenes.draws,
        "objective": "mean distance over each iteration's draws (domain randomisation)",
    }


def open_loop_walk_and_gradient(
    robot,
    weights: np.ndarray,
    scenes: Sequence[Scene],
    interval: int,
    rolls: Callable[[Scene], tuple],
    frequency: float | None = None,
) -> tuple[float, np.ndarray, list[float]]:
    """The sinusoid controller ``weights`` (G, K + 1): (mean distance over ``scenes`` (m),
    the gradient (G, K + 1) of the loss the search minimises -- minus that mean: the mean of
    the per-scene task gradients --, the per-scene distances (m)). Each scene's walk is played with
    its push at the start of the control interval (``interval`` steps) that holds it, as the
    closed loop and the evaluation apply it; ``rolls(scene)``: the two `CheckpointedRollout`
    s of its model (`pushed_loss_and_gradient`); ``frequency``: Hz (None: the robot's)."""
    frequency = robot.frequency if frequency is None else frequency
    K = len(scenes)
    total, per_scene, grad = 0.0, [], np.zeros_like(np.asarray(weights, np.float64))
    for sc in scenes:
        # Walking draws nothing from the restart generator (legged objectives only).
        task = Task(robot, sc.model, sc.state, None, particles=sc.particles)
        push = None
        if sc.disturbance is not None:
            push = (interval * sc.disturbance.push_interval(interval), sc.disturbance.dv)
        loss, g, _ = pushed_loss_and_gradient(
            rolls(sc), sc.state, task, weights, sc.steps, frequency, [sc.steps], push
        )
        walked = -(loss + sc.x0)  # the task's loss is minus the centre of mass x at the end
        per_scene.append(walked)
        total += walked
        grad += g
    return total / K, grad / K, per_scene


def optimise_open_loop_randomised(
    robot,
    scenes: TrainingScenes,
    interval: int,
    iterations: int = 30,
    lr: float = 0.1,
    seed: int = 0,
    progress=None,
) -> ClosedLoopResult:
    """`optimise_open_loop` on the mean distance over each iteration's draws of ``scenes``
    (a fresh `TrainingScenes`): the same seeded start and search; ``actuation`` is the kept
    weights' on the nominal horizon, ``draws`` as in `optimise_closed_loop_randomised`."""
    rng = np.random.default_rng([seed, 1])
    weights = rng.normal(0.0, 0.5, size=(robot.num_groups, BASIS + 1))
    search = BacktrackingAdam(weights, lr)
    cache: dict[Realised, tuple] = {}

    def rolls(sc: Scene) -> tuple:
        if sc.key not in cache:
            cache[sc.key] = (CheckpointedRollout(sc.model), CheckpointedRollout(sc.model))
        return cache[sc.key]

    distance, per_scene = [], []
    for _ in range(iterations):
        w = search.weights
        walked, grad, each = open_loop_walk_and_gradient(robot, w, scenes.draw(), interval, rolls)
        search.update(-walked, w, adam_moments(search.moments, grad))
        distance.append(walked)
        per_scene.append(each)
        if progress is not None:
            progress(distance[-1])
    best_loss, best_w, _ = search.best
    distance.append(-best_loss)
    nominal = scenes.nominal()
    act, _ = actuation_from(best_w, nominal.steps, nominal.model.dt, robot.frequency)
    settings = {"lr": lr, "steps": nominal.steps, "seed": seed, **_settings(scenes)}
    draws = _records(scenes.history, per_scene)
    return ClosedLoopResult(distance, np.zeros((0, 0)), act, settings, best_w, draws=draws)
