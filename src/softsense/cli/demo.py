"""``softsense demo``: the small actuated crawler, simulated into a GIF and a JSON summary."""

from __future__ import annotations

import json
from pathlib import Path

from .args import MAX_FPS, MAX_RES, MAX_SECONDS, check_device, check_out_dir, float_in, int_in


def add_parsers(sub) -> None:
    """Add ``demo`` to ``sub``."""
    p = sub.add_parser(
        "demo",
        help="simulate a small actuated soft robot and write a GIF + summary",
        description="Simulate the 2D crawler under a periodic actuation (2 s of simulated time "
        "by default) and write OUT/demo.gif and OUT/summary.json.",
    )
    p.add_argument("--out", default="demo-output", help="output folder (default: %(default)s)")
    p.add_argument(
        "--seconds",
        type=float_in(0.0, MAX_SECONDS, lo_open=True),
        default=2.0,
        help=f"simulated time in s, in (0, {MAX_SECONDS:g}] (default: %(default)s)",
    )
    p.add_argument(
        "--res",
        type=int_in(8, MAX_RES),
        default=128,
        help=f"grid nodes per axis, 8 to {MAX_RES} (default: %(default)s)",
    )
    p.add_argument(
        "--fps", type=int_in(1, MAX_FPS), default=25, help="video frames per simulated second"
    )
    p.add_argument("--device", default=None, help="warp device (default: cuda if present)")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args) -> int:
    check_out_dir(args.out)
    check_device(args.device)
    from ..robots import crawler2d, periodic_actuation
    from ..sim import as_actuation
    from ..viz.frames import label_colors, write_video
    from ..viz.record import record_rollout

    model, state = crawler2d(res=args.res).finalize(device=args.device)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    steps = int(round(args.seconds / model.dt))
    act = as_actuation(model, periodic_actuation(steps, model.dt, model.num_groups))
    rec = record_rollout(
        model,
        state,
        act,
        label_colors(model.group.numpy()),
        model.domain_size,
        fps=args.fps,
        desc="simulating crawler2d",
    )
    gif = write_video(out / "demo.gif", rec.frames, fps=args.fps)
    x0, x1 = state.x.numpy(), rec.final.x.numpy()
    summary = {
        "robot": "crawler2d",
        "particles": model.num_particles,
        "actuator_groups": model.num_groups,
        "grid": [model.res] * model.dim,
        "dt_s": model.dt,
        "steps": steps,
        "simulated_s": steps * model.dt,
        "distance_travelled_m": float(x1[:, 0].mean() - x0[:, 0].mean()),
        "max_abs_green_strain": rec.max_abs_strain,
        "wall_time_s": rec.wall_time_s,
        "particle_steps_per_s": model.num_particles * steps / rec.wall_time_s,
        "device": str(model.device),
        "video": str(gif),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    print(f"wrote {gif} and {out / 'summary.json'}")
    return 0
