"""Walk with a controller that sees only the placed sensors, through the learned observer.

Every ``interval`` simulation steps the strain and strain-rate readings of the tau placed
sensors (`sensor_readings_torch` on the particles' F and C) go through the frozen encoder of a
proprioception run (`softsense.models.DeployedObserver`, latent mean, 8-d) to a small MLP
that sets the actuation of every actuator group for the interval (tanh). Nothing else reaches
the controller: no clock, no positions. How a command becomes actuation over the interval is the
``hold`` (`held_actuation`); `softsense control` uses ``"line"``, a line segment from a start
to an end value, both picked at each control step. The controller's weights are optimised
with backtracking Adam (the open-loop baseline's search) by differentiating the distance
walked through the simulator (`torch_bridge.simulate`, one call per interval), the sensors
and the frozen encoder.

Baselines, with the same number of gradient iterations: the *blind* controller -- the same MLP
fed a constant input instead of the latent, so its actuation is constant in time -- and the
open-loop sinusoid controller of the motion datasets (`open_loop`, backtracking Adam).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from ..models import drawing_from, seeded
from ..sensing import sensor_readings_torch
from ..sim.adjoint import CheckpointedRollout
from ..sim.torch_bridge import simulate
from .open_loop import BASIS, BacktrackingAdam, Task, actuation_from, adam_moments
from .open_loop import loss_and_gradient as open_loop_loss_and_gradient


class LatentController(nn.Module):
    """(B, latent) observer state -> (B, outputs) commands in [-1, 1]: ``outputs`` is
    `command_size` (G actuator groups, or 2 G for the ``"line"`` hold). ``blind=True``
    replaces the input by a constant (ones), the baseline that cannot see the robot."""

    def __init__(self, latent: int, outputs: int, hidden: int = 32, blind: bool = False) -> None:
        super().__init__()
        self.blind = blind
        self.net = nn.Sequential(nn.Linear(latent, hidden), nn.Tanh(), nn.Linear(hidden, outputs))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        if self.blind:
            z = torch.ones_like(z)
        return torch.tanh(self.net(z))


@dataclass
class ClosedLoopResult:
    """``distance`` (iterations + 1,) m walked by the centre of mass towards +x at each
    iteration, then by the controller kept (the best evaluated); ``latents`` (intervals,
    latent) and ``actuation`` (steps, G) of that controller's rollout; ``weights`` or
    ``controller``: the controller kept itself."""

    distance: list[float]
    latents: np.ndarray
    actuation: np.ndarray
    settings: dict = field(default_factory=dict)
    #: The controller kept: the open loop's (G, K + 1) sinusoid weights (`actuation_from`
    #: plays them for any horizon), or the closed loop's / blind `LatentController`.
    weights: np.ndarray | None = None
    controller: LatentController | None = None
    #: Domain randomisation (`softsense.control.randomised`): per iteration, per draw, the
    #: scenario's name, seed and distance (m); empty for an undisturbed optimisation.
    draws: list = field(default_factory=list)


def closed_loop_rollout(
    model,
    state,
    observer,
    controller: LatentController,
    sensors: np.ndarray,
    steps: int,
    interval: int,
    engines: list[CheckpointedRollout] | None = None,
    average: bool = False,
    truncate: int | None = None,
    hold: str = "step",
    disturbance=None,
    on_interval=None,
):
    """Run the closed loop for ``steps`` steps; returns (final x (P, d) tensor, latents
    (K, latent) tensor, actuation (steps, G) tensor). ``sensors``: particle indices of the
    placed sensors in the observer's order. ``engines``: one reusable `CheckpointedRollout`
    per interval (each interval's backward is pending until the loss is differentiated).
    ``average``: the observer reads the sensors averaged over the steps of the interval that
    just ended (see `SensorReader`) rather than their instantaneous values. ``truncate``:
    cut the gradient's path through the body state every ``truncate`` control intervals
    (truncated backpropagation through time, see `optimise_closed_loop`); the rollout itself
    is unchanged. ``hold``: how the actuators follow each command (`held_actuation`).
    ``disturbance``: a `softsense.control.scenarios.Disturbance` (a push, applied to the
    velocities at the start of the control interval that contains its step; None: none).
    ``on_interval(step, x, v)``: called with each interval's start state (after a push) and
    the final state, x and v (P, d) tensors (to record the walk)."""
    x, v, C, F = _state_tensors(state)
    reader = SensorReader(sensors, next(observer.parameters()).dtype, average)
    ctrl_dtype = next(controller.parameters()).dtype
    readings = reader.instant(F, C)
    latents, acts = [], []
    carry = torch.zeros_like(x)
    previous = torch.zeros(model.num_groups, dtype=torch.float64)
    for k, start in enumerate(range(0, steps, interval)):
        n = min(interval, steps - start)
        if truncate and k > 0 and k % truncate == 0:
            # x - x.detach() is zero but carries this window's gradient of the positions, so
            # the returned x keeps its value and the gradient is the sum over the windows.
            carry = carry + (x - x.detach())
            x, v, C, F, readings = (t.detach() for t in (x, v, C, F, readings))
            previous = previous.detach()  # the ramp's start is part of the window's state
        if disturbance is not None:
            v = pushed(disturbance, k, interval, v)
        if on_interval is not None:
            on_interval(start, x, v)
        z = observer(readings)  # (1, latent)
        a = controller(z.to(ctrl_dtype))[0].double()  # (G,)
        latents.append(z[0])
        act = held_actuation(previous, a, n, hold)
        previous = a
        acts.append(act)
        engine = engines[k] if engines is not None else None
        x, v, C, F, readings = reader.advance(model, x, v, C, F, act, engine)
    if on_interval is not None:
        on_interval(steps, x, v)
    return x + carry, torch.stack(latents), torch.cat(acts)


def pushed(disturbance, k: int, interval: int, v: torch.Tensor) -> torch.Tensor:
    """Velocities ``v`` (P, d) at the start of control interval ``k``: plus the push's ``dv``
    on every particle where ``k`` is the disturbance's `push_interval`, else ``v`` itself."""
    if k != disturbance.push_interval(interval):
        return v
    return v + torch.as_tensor(disturbance.dv, dtype=v.dtype, device=v.device)


def open_loop_rollout(
    model,
    state,
    actuation,
    interval: int,
    disturbance=None,
    on_interval=None,
    engine: CheckpointedRollout | None = None,
) -> torch.Tensor:
    """Play the actuation sequence ``actuation`` (steps, G) from ``state`` in control
    intervals of ``interval`` steps, as the closed loop runs (one `simulate` call per
    interval); returns the final x (P, d) tensor. ``disturbance`` and ``on_interval`` as in
    `closed_loop_rollout` (the push lands at the same step as there). ``engine``: one
    `CheckpointedRollout` reused for every interval (no gradient is taken through it)."""
    x, v, C, F = _state_tensors(state)
    act = torch.as_tensor(np.asarray(actuation, np.float64))
    steps = len(act)
    for k, start in enumerate(range(0, steps, interval)):
        if disturbance is not None:
            v = pushed(disturbance, k, interval, v)
        if on_interval is not None:
            on_interval(start, x, v)
        xs, vs, Cs, Fs = simulate(
            model, x, v, act[start : start + interval], C0=C, F0=F, engine=engine
        )
        x, v, C, F = xs[-1], vs[-1], Cs[-1], Fs[-1]
    if on_interval is not None:
        on_interval(steps, x, v)
    return x


class SensorReader:
    """What the controller reads at each control step: the (1, tau, 2 d) strain and strain
    rate of the placed sensors, from the interval that just ended.

    ``average=False``: the instantaneous readings at the interval's last step (what the
    datasets record per frame). ``average=True``: the mean over the interval's steps. Why:
    the strain *rate* of a single particle (from its affine velocity C) changes from one
    simulation step to the next by much more than the gait does, and one noisy sample per
    control step makes the latent jump; a sensor that integrates over its sampling period is
    also what real strain gauges with an anti-alias filter deliver. The first control step
    reads the initial state."""

    def __init__(self, sensors: np.ndarray, dtype: torch.dtype, average: bool) -> None:
        self.idx = torch.from_numpy(np.asarray(sensors, np.int64))
        self.dtype, self.average = dtype, average

    def instant(self, F: torch.Tensor, C: torch.Tensor) -> torch.Tensor:
        return sensor_readings_torch(F[self.idx], C[self.idx]).to(self.dtype)[None]

    def advance(self, model, x, v, C, F, act: torch.Tensor, engine=None):
        """Simulate ``act`` (n, G) from (x, v, C, F); returns the new state and readings."""
        n = len(act)
        observe = list(range(1, n + 1)) if self.average else [n]
        xs, vs, Cs, Fs = simulate(model, x, v, act, C0=C, F0=F, engine=engine, observe=observe)
        if self.average:
            readings = sensor_readings_torch(Fs[:, self.idx], Cs[:, self.idx]).mean(dim=0)
            readings = readings.to(self.dtype)[None]
        else:
            readings = self.instant(Fs[-1], Cs[-1])
        return xs[-1], vs[-1], Cs[-1], Fs[-1], readings


HOLDS = ("step", "ramp", "line")


def check_hold(hold: str) -> None:
    """Raises ValueError unless ``hold`` is one of `HOLDS`."""
    if hold not in HOLDS:
        raise ValueError(f"hold must be one of {HOLDS}, got {hold!r}")


def command_size(groups: int, hold: str) -> int:
    """How many numbers the controller gives per control step for ``groups`` actuator groups:
    G for the ``"step"`` and ``"ramp"`` holds, 2 G (start and end values) for ``"line"``.
    Raises ValueError for an unknown ``hold``."""
    check_hold(hold)
    return 2 * groups if hold == "line" else groups


def held_actuation(previous: torch.Tensor, command: torch.Tensor, n: int, hold: str):
    """(n, G) actuation of one control interval of ``n`` steps that follows ``command``
    ((G,), or (2 G,) for ``"line"``).

    ``"step"``: zero-order hold, ``command`` for all n steps. ``"ramp"``: first-order hold, a
    linear ramp from ``previous`` (the last command; zeros -- actuators at rest -- before the
    first) that reaches ``command`` at the interval's last step: an actuator that cannot jump.
    ``"line"``: the command is the interval's first G values and then its last G values; the
    actuation goes linearly from the one to the other over the interval (a line segment
    chosen at each control step, from the state just read, so there is no lag).

    A step hold every 20 ms cost the optimised biped2d open-loop gait 0.4 cm of 23.9, a ramp
    0.15 cm; yet in closed loop the ramp did worse (18.1 vs 23.1 cm after 30 iterations),
    because the command is only reached one interval later (docs/results.md). Line segments
    follow the gait without that lag, and closely even at long intervals (the same gait,
    line-held: 23.83 / 23.69 / 23.67 cm at 20 / 30 / 40 ms; step-held at 40 ms: 16.2 cm).
    Fewer control steps mean fewer chances for a latent error to change the actuation: from
    an imitation at 30 ms the closed loop walked 24.5 / 23.7 / 24.5 cm (three fit seeds).
    Raises ValueError for any other ``hold`` (before the first interval is simulated, since
    every rollout calls this first)."""
    check_hold(hold)
    if hold == "step":
        return command.expand(n, -1)
    if hold == "line":
        groups = len(command) // 2
        fraction = torch.arange(n, dtype=command.dtype) / max(n - 1, 1)
        return command[:groups] + (command[groups:] - command[:groups]) * fraction[:, None]
    fraction = torch.arange(1, n + 1, dtype=command.dtype) / n
    return previous + (command - previous) * fraction[:, None]


def line_command(chunk: torch.Tensor) -> torch.Tensor:
    """The ``"line"`` hold's command (2 G,) that follows a stretch of actuation ``chunk``
    (n, G) best: the least-squares line over the interval, as its (first, last) values,
    clipped to tanh's open range."""
    n = len(chunk)
    if n == 1:
        ends = torch.cat([chunk[0], chunk[0]])
    else:
        u = torch.arange(n, dtype=chunk.dtype) / (n - 1)
        design = torch.stack([1 - u, u], dim=1)  # (n, 2): weights of the first and last value
        ends = torch.linalg.lstsq(design, chunk).solution.reshape(-1)  # (first G, last G)
    return ends.clamp(-0.999, 0.999)


def _state_tensors(state) -> tuple[torch.Tensor, ...]:
    """A Warp `State` as float64 tensors x, v (P, d) and C, F (P, d, d); F = I + H is formed in
    float64, so a float32 state's small strains are kept (the torch bridge takes F0 - I back
    in float64 too)."""
    x, v, C, H = (torch.from_numpy(a.numpy()).double() for a in state.arrays())
    return x, v, C, H + torch.eye(H.shape[-1], dtype=torch.float64)


def _com_x(model, x: torch.Tensor) -> torch.Tensor:
    mass = torch.from_numpy(model.mass.numpy()).double()
    return (mass * x[:, 0]).sum() / mass.sum()


def controller_search(
    observer,
    sensors: np.ndarray,
    dim: int,
    groups: int,
    hold: str,
    blind: bool,
    seed: int,
    lr: float,
    controller: LatentController | None = None,
):
    """What a closed-loop optimisation starts from: the observer frozen (only the controller
    learns), ``controller`` or a fresh one seeded with ``seed`` (its latent size read from the
    observer; ``command_size(groups, hold)`` outputs), and a `BacktrackingAdam` at ``lr`` on its
    flattened weights. Returns (controller, its parameters, their dtype, the search)."""
    for p in observer.parameters():  # the observer is frozen: only the controller learns
        p.requires_grad_(False)
    latent = observer(torch.zeros(1, len(sensors), 2 * dim)).shape[-1]
    if controller is None:
        with drawing_from(seeded(seed)):
            controller = LatentController(latent, command_size(groups, hold), blind=blind)
    params = list(controller.parameters())
    search = BacktrackingAdam(parameters_to_vector(params).detach().double().numpy(), lr)
    return controller, params, params[0].dtype, search


def optimise_closed_loop(
    model,
    state,
    observer,
    sensors: np.ndarray,
    steps: int,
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
    """Maximise the distance walked in ``steps`` steps over the controller's weights, from a
    fresh seeded controller or from ``controller`` (e.g. one from `imitate`).

    The search is the open-loop baseline's: `BacktrackingAdam` on the flattened weights (a
    step that walks less is taken back and retried at half the step size), so both
    controllers get the same optimiser and iteration budget. Why: through 50 closed-loop
    control steps of contact-rich walking the distance is rough in the weights, and plain
    Adam wandered off good controllers (per-iteration distances fell from 16.6 to -4.7 cm).

    ``truncate``: backpropagate through at most ``truncate`` control intervals of body state
    (the distance walked is the sum of the displacements of the windows; each window's is
    differentiated from its detached start state). Why: the 0.5 s closed loop is chaotic in
    the controller's weights -- perturbing them by 1e-8 changed the distance walked by 0.7 cm
    (biped2d, docs/results.md) -- so the full-horizon gradient describes the walk only
    within a tiny neighbourhood; the truncated one is biased but well conditioned.

    ``seed``: the fresh controller's weights come from a generator seeded with it (the
    weights of ``torch.manual_seed(seed)`` then `LatentController`, without touching torch's
    global generator); the search itself draws no random numbers.
    """
    controller, params, dtype, search = controller_search(
        observer, sensors, model.dim, model.num_groups, hold, blind, seed, lr, controller
    )
    engines = [CheckpointedRollout(model) for _ in range(0, steps, interval)]
    x0 = _com_x(model, torch.from_numpy(state.x.numpy()).double())
    distance = []
    kept = None  # (latents, actuation) of the best rollout so far
    for _ in range(iterations):
        w = search.weights
        vector_to_parameters(torch.from_numpy(w).to(dtype), params)
        for p in params:
            p.grad = None
        x, z, act = closed_loop_rollout(
            model, state, observer, controller, sensors, steps, interval, engines, average,
            truncate, hold,
        )  # fmt: skip
        walked = _com_x(model, x) - x0
        (-walked).backward()
        grad = torch.cat([p.grad.flatten() for p in params]).double().numpy()
        search.update(-float(walked.detach()), w, adam_moments(search.moments, grad))
        if search.best[1] is w:  # this rollout is the best so far (the rollout is deterministic)
            kept = (z.detach().numpy(), act.detach().numpy())
        distance.append(float(walked.detach()))
        if progress is not None:
            progress(distance[-1])
    # The controller kept is the best one evaluated, as for the open-loop baseline.
    vector_to_parameters(torch.from_numpy(search.best[1]).to(dtype), params)
    distance.append(-search.best[0])
    return ClosedLoopResult(
        distance,
        *kept,
        controller=controller,
        settings={
            "lr": lr,
            "interval": interval,
            "steps": steps,
            "blind": blind,
            "seed": seed,
            "average": average,
            "truncate": truncate,
            "hold": hold,
            "search": "backtracking Adam",
        },
    )


def optimise_open_loop(
    robot,
    model,
    state,
    steps: int,
    iterations: int = 30,
    lr: float = 0.1,
    seed: int = 0,
    progress=None,
) -> ClosedLoopResult:
    """The open-loop sinusoid controller of the motion datasets, optimised for distance with
    the same iteration budget (backtracking Adam from a seeded random start)."""
    rng = np.random.default_rng([seed, 1])
    task = Task(robot, model, state, rng)
    weights = rng.normal(0.0, 0.5, size=(model.num_groups, BASIS + 1))
    search = BacktrackingAdam(weights, lr)
    roll = CheckpointedRollout(model)
    x0 = float(-task(state.x.numpy())[0])
    distance = []
    for _ in range(iterations):
        w = search.weights
        loss, grad, _ = open_loop_loss_and_gradient(
            roll, state, task, w, steps, robot.frequency, [steps]
        )
        search.update(loss, w, adam_moments(search.moments, grad))
        distance.append(-loss - x0)
        if progress is not None:
            progress(distance[-1])
    best_loss, best_w, _ = search.best
    distance.append(-best_loss - x0)  # the controller kept: the best one found
    act, _ = actuation_from(best_w, steps, model.dt, robot.frequency)
    return ClosedLoopResult(
        distance, np.zeros((0, 0)), act, {"lr": lr, "steps": steps, "seed": seed}, best_w
    )


def imitate(
    model,
    state,
    observer,
    sensors: np.ndarray,
    actuation: np.ndarray,
    interval: int,
    epochs: int = 3000,
    lr: float = 3e-3,
    seed: int = 0,
    average: bool = False,
    input_noise: float = 0.0,
    copies: int = 8,
    hold: str = "step",
) -> tuple[LatentController, float]:
    """A closed-loop controller that starts from a gait: run the open-loop ``actuation``
    (steps, G) as the closed loop would play it with ``hold`` -- ``"step"``: each interval's
    mean held constant; ``"ramp"``: a ramp to the gait's value at the interval's last step;
    ``"line"``: the interval's least-squares line segment (`line_command`, `held_actuation`)
    -- record the observer's latent at every control step (read as the
    closed loop reads it, see `SensorReader`), and fit the controller (latent -> that
    interval's command) by least squares. Returns the controller and the fit's RMS error.
    The fitted controller still reads nothing but the sensors: it has learnt which actuation
    goes with which observed body state along the gait.

    ``input_noise`` > 0: fit on ``copies`` noisy copies of the latents, each dimension
    perturbed by Gaussian noise of ``input_noise`` times its standard deviation along the gait
    (the RMS returned is still that of the clean latents). Why: in playback the closed loop
    drifts off the recorded latents at once, and a controller fitted to the exact points
    answers those nearby latents with large, arbitrary swings; noise makes it smooth around
    the gait. On biped2d (tau = 20) it raised the playback distance from 16.7 / 15.1 cm
    (two fit seeds, no noise) to 19.7 / 18.0 cm at 0.2 (docs/results.md).

    ``seed``: one generator seeded with it gives the controller's initial weights and then the
    input noise (the stream of ``torch.manual_seed(seed)`` before; torch's global generator is
    neither read nor changed)."""
    gen = seeded(seed)
    steps = len(actuation)
    x, v, C, F = _state_tensors(state)
    reader = SensorReader(sensors, next(observer.parameters()).dtype, average)
    act = torch.from_numpy(np.asarray(actuation, np.float64))
    zs, targets = [], []
    previous = torch.zeros(act.shape[1], dtype=torch.float64)
    with torch.no_grad():
        readings = reader.instant(F, C)
        for start in range(0, steps, interval):
            chunk = act[start : start + interval]
            zs.append(observer(readings)[0].float())
            # The command the controller should give here (within tanh's range).
            if hold == "line":
                command = line_command(chunk)
            else:
                command = (chunk.mean(0) if hold == "step" else chunk[-1]).clamp(-0.999, 0.999)
            targets.append(command.float())
            played = held_actuation(previous, command, len(chunk), hold)
            previous = command
            x, v, C, F, readings = reader.advance(model, x, v, C, F, played)
    z, a = torch.stack(zs), torch.stack(targets)
    with drawing_from(gen):
        controller = LatentController(z.shape[1], a.shape[1])
    opt = torch.optim.Adam(controller.parameters(), lr=lr)
    spread = input_noise * z.std(dim=0, correction=0, keepdim=True)  # 0 for one step
    reps = copies if input_noise > 0 else 1
    z_fit, a_fit = z.repeat(reps, 1), a.repeat(reps, 1)
    for _ in range(epochs):
        opt.zero_grad()
        if input_noise > 0:
            noise = torch.randn(z_fit.shape, generator=gen, dtype=z_fit.dtype)
            noisy = z_fit + spread * noise
        else:
            noisy = z_fit
        loss = torch.mean((controller(noisy) - a_fit) ** 2)
        loss.backward()
        opt.step()
    with torch.no_grad():
        rms = float(torch.mean((controller(z) - a) ** 2).sqrt())
    return controller, rms
