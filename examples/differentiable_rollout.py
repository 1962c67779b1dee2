"""Optimise an actuation sequence with torch.optim through the differentiable simulator.

Run: python examples/differentiable_rollout.py
The crawler's four actuator groups get a free actuation value per 200-step interval; Adam
maximises the distance its centre of mass travels towards -x in 0.5 s.
"""

from __future__ import annotations

import torch
import warp as wp

from softsense.robots import crawler2d
from softsense.sim.adjoint import CheckpointedRollout
from softsense.sim.torch_bridge import simulate

wp.config.quiet = True
wp.config.log_level = wp.LOG_WARNING


def main(iterations: int = 5) -> list[float]:
    """Run the optimisation; returns the distance (m) reached at each iteration."""
    model, state = crawler2d(res=64).finalize(precision="float32")
    steps = int(0.5 / model.dt)
    interval = 200
    knots = torch.zeros((steps + interval - 1) // interval, model.num_groups, requires_grad=True)
    x0 = torch.from_numpy(state.x.numpy())
    v0 = torch.zeros_like(x0)
    opt = torch.optim.Adam([knots], lr=0.3)
    history = []
    engine = CheckpointedRollout(model)  # reused: keeps its buffers between iterations
    for it in range(iterations):
        act = torch.tanh(knots).repeat_interleave(interval, dim=0)[:steps]
        x, _, _, _ = simulate(model, x0, v0, act, engine=engine)
        distance = x0[:, 0].mean() - x[-1, :, 0].mean()
        opt.zero_grad()
        (-distance).backward()
        opt.step()
        history.append(float(distance.detach()))
        print(f"iteration {it}: distance towards -x {history[-1] * 100:.2f} cm")
    return history


if __name__ == "__main__":
    main()
