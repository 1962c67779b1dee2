"""Motion data with disturbed motion: the scenario of each restart of a ``disturbed`` profile.

A motion profile with ``disturbed=True`` (``heldout-disturbed``) runs every restart -- its
controller optimisation and every stored rollout -- in one realised scenario of the disturbance
suite (`softsense.control.scenarios`), so a split by restart keeps the disturbed walks of a
restart together. The mix (`restart_scenario`), for ``n`` = the suite's scenarios of the
robot's dimension that are trained in (`softsense.control.scenarios.training_scenarios`:
every one but ``long-2s``; biped2d: 8):

- every third restart (``restart % 3 == 0``) is ``nominal``: a third of the restarts, and
  each is restart ``r`` of the undisturbed profile item for item (the same controller draws,
  the same scene);
- the others cycle through the ``n - 1`` disturbed scenarios in suite order (push-back,
  push-forward[, push-lateral in 3D], friction-0.2, friction-1.0, slope-up-5, slope-down-5,
  payload), so with 18 restarts each of biped2d's 7 gets one or two;
- a scenario's random parts (a push's time and size) are realised with a seed drawn from
  ``numpy.random.default_rng((seed, restart, SCENARIO_STREAM))``, against the profile's
  horizon: the same configuration for the same (base seed, restart) in any worker.

A restart's scenario depends on (seed, restart) only, not on how many restarts the store
has. The motion data itself is the robot's only: a payload's particles (appended after the
robot's) are simulated but not stored, the centre of mass is the robot's, and the candidates
(indices into the robot's particles) are unchanged, so readings and targets mean what they
mean in every other motion store. In a pushed restart the velocity change is applied at the
simulation step that holds the push time (`softsense.control.scenarios.Disturbance.step`;
the data has no control interval to round it to), and the gradient of the optimisation goes
through it exactly (`softsense.control.open_loop.pushed_loss_and_gradient`).

Walking robots only: the suite is for walkers, and a clamped robot is refused
(`check_disturbed_robot`).
"""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from ..control.scenarios import Payload, Realised, training_scenarios, with_payload

#: The third seed word of the generator that seeds a restart's scenario realisation
#: (``(seed, restart, SCENARIO_STREAM)``), apart from its weights' and its controller draws'.
SCENARIO_STREAM = 2
#: Every this-many-th restart (restart % NOMINAL_EVERY == 0) is undisturbed.
NOMINAL_EVERY = 3
#: The mix as recorded in a disturbed store's settings (a change of the rule is a new store).
MIX = (
    "restart % 3 == 0: nominal; the others cycle through the suite's other training "
    "scenarios in suite order; seeds from (seed, restart, 2)"
)


def scenario_names(robot) -> list[str]:
    """The scenario names a disturbed store's per-item ``scenario`` indexes, in that order:
    ``nominal``, then the suite's other training scenarios for ``robot``'s dimension."""
    names = [s.name for s in training_scenarios("all", robot.dim)]
    return ["nominal", *(n for n in names if n != "nominal")]


def check_disturbed_robot(robot, profile_name: str) -> None:
    """One-line ValueError unless ``robot`` can walk in the suite: it has no clamped
    particles, and (for the payload) one material model."""
    if np.asarray(robot.clamped, bool).any():
        raise ValueError(
            f"profile {profile_name} walks a robot through the disturbance suite; "
            f"{robot.name} is clamped (choose a walking robot, or another profile)"
        )
    if "payload" in scenario_names(robot):
        with_payload(robot, Payload())  # a robot of several material models is refused here


def restart_scenario(robot, duration_s: float, seed: int, restart: int) -> tuple[int, Realised]:
    """(index into `scenario_names` (robot), the realised configuration) of restart
    ``restart`` of a disturbed store with base seed ``seed`` and rollouts of ``duration_s``
    seconds (the horizon of every scenario of the data). See the module docstring."""
    from ..control.scenarios import SCENARIOS

    names = scenario_names(robot)
    restart = int(restart)
    if restart % NOMINAL_EVERY == 0:
        index = 0
    else:
        before = restart - restart // NOMINAL_EVERY - 1  # disturbed restarts before this one
        index = 1 + before % (len(names) - 1)
    rng = np.random.default_rng([int(seed), restart, SCENARIO_STREAM])
    drawn = int(rng.integers(2**31))
    return index, SCENARIOS[names[index]].realise(drawn, seconds=duration_s)


def restart_records(robot, duration_s: float, seed: int, restarts: int) -> list[dict]:
    """Per restart, what a disturbed store's ``meta["restart_scenarios"]`` records: the
    restart, its ``scenario`` index and the realised configuration's fields (``name``,
    ``seed``, ``friction``, ``slope_deg``, ``push`` {time_s, dv}, ``payload``, ``seconds``,
    ``shift_x``; see `softsense.control.scenarios.Realised`)."""
    out = []
    for r in range(restarts):
        index, realised = restart_scenario(robot, duration_s, seed, r)
        out.append({"restart": r, "scenario": index, **asdict(realised)})
    return out
