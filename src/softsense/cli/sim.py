"""``softsense robots``, ``show`` and ``simulate``: the robot library, simulated."""

from __future__ import annotations

import json
from pathlib import Path

from .args import (
    MAX_FPS,
    MAX_IMAGE,
    MAX_STEPS,
    NONNEG,
    ROBOT_NAMES,
    SEED,
    check_device,
    check_out_file,
    float_in,
    int_in,
)

#: The flags of a mesh ROBOT (`add_mesh_options`), named as `softsense.robots.resolve_robot`'s
#: options: flag -> keyword.
MESH_FLAGS = {
    "--spacing": "spacing",
    "--scale": "scale",
    "--youngs": "youngs",
    "--poisson": "poisson",
    "--density": "density",
    "--groups": "groups",
    "--clamp": "clamp",
}


def add_mesh_options(p) -> None:
    """Add the flags that fill a mesh robot (an .stl/.obj/.ply ROBOT; `resolve_robot`):
    ``--spacing`` (required for a mesh), ``--scale``, ``--youngs``, ``--poisson``,
    ``--density``, ``--groups`` and ``--clamp``. Read them back with `mesh_options`."""
    g = p.add_argument_group("mesh robots (an .stl, .obj or .ply ROBOT)")
    g.add_argument(
        "--spacing",
        type=float_in(0, 1, lo_open=True),
        default=None,
        metavar="M",
        help="particle spacing in metres of the scaled mesh (required for a mesh)",
    )
    g.add_argument(
        "--scale",
        type=float_in(0, None, lo_open=True),
        default=None,
        help="factor on the mesh's vertices, e.g. 0.001 for a mesh in mm (default 1)",
    )
    g.add_argument(
        "--youngs", type=float_in(0, None, lo_open=True), default=None, metavar="PA",
        help="Young's modulus in Pa (default 5e4)",
    )  # fmt: skip
    g.add_argument("--poisson", type=float_in(), default=None, help="Poisson ratio (default 0.3)")
    g.add_argument(
        "--density", type=float_in(0, None, lo_open=True), default=None, metavar="KG_M3",
        help="density in kg/m^3 (default 1000)",
    )  # fmt: skip
    g.add_argument(
        "--groups",
        type=int_in(1, 1024),
        default=None,
        metavar="K",
        help="K actuator groups: slabs of equal particle count along the longest horizontal "
        "axis (default: none, a passive body)",
    )
    g.add_argument(
        "--clamp",
        choices=("bottom", "none"),
        default=None,
        help="bottom: clamp the particles within one spacing of the lowest point (a "
        "fixed-base robot); none (default): free",
    )


def mesh_options(args) -> dict:
    """The mesh flags `add_mesh_options` added that were given, as `resolve_robot` keywords."""
    options = {kw: getattr(args, kw, None) for kw in MESH_FLAGS.values()}
    return {kw: value for kw, value in options.items() if value is not None}


def add_parsers(sub) -> None:
    """Add ``robots``, ``show`` and ``simulate`` to ``sub``."""
    _add_robot_commands(sub)


def _add_robot_commands(sub) -> None:
    names = ", ".join(ROBOT_NAMES)
    p = sub.add_parser(
        "robots",
        help="list the robot library",
        description="List the library robots with particle and actuator counts.",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=cmd_robots)

    p = sub.add_parser(
        "show",
        help="draw a robot with its actuator groups and candidate sensors",
        description=f"Draw ROBOT ({names}, a .toml/.yaml spec file or an .stl/.obj/.ply "
        "mesh with --spacing) at rest, coloured by actuator group (grey = passive, dark = "
        "clamped), with the candidate sensor particles marked.",
    )
    p.add_argument("robot", help="library name, robot spec file or mesh file")
    p.add_argument("--out", default="robot.png", help="PNG to write (default: %(default)s)")
    p.add_argument(
        "--candidates",
        type=NONNEG,
        default=None,
        help="candidate sensors to mark (0: none; default: 400, or every unclamped particle of "
        "a robot with fewer)",
    )
    p.add_argument("--seed", type=SEED, default=0, help="seed of the candidate choice")
    p.add_argument("--size", type=int_in(16, MAX_IMAGE), default=512, help="image edge in pixels")
    add_mesh_options(p)
    p.set_defaults(func=cmd_show)

    p = sub.add_parser(
        "simulate",
        help="simulate a robot under its default periodic actuation",
        description=f"Simulate ROBOT ({names}, a spec file or a mesh file with --spacing) "
        "under its default periodic actuation and write a video (.gif or .mp4) plus a JSON "
        "summary (distance travelled, max strain, wall time).",
    )
    p.add_argument("robot", help="library name, robot spec file or mesh file")
    p.add_argument(
        "--steps",
        type=int_in(1, MAX_STEPS),
        default=None,
        help=f"steps to simulate, 1 to {MAX_STEPS} (default: 2 s)",
    )
    p.add_argument("--out", default="run.gif", help="video to write (default: %(default)s)")
    p.add_argument("--summary", default=None, help="JSON summary path (default: next to --out)")
    p.add_argument(
        "--amplitude", type=float_in(), default=None, help="actuation amplitude override"
    )
    p.add_argument(
        "--fps", type=int_in(1, MAX_FPS), default=25, help="video frames per simulated second"
    )
    p.add_argument("--size", type=int_in(16, MAX_IMAGE), default=384, help="video edge in pixels")
    p.add_argument(
        "--color",
        default="group",
        help="colour particles by: group (actuators), speed, or a sensor channel "
        "(strain_xx, strain_yy, [strain_zz,] rate_xx, ...); default: %(default)s",
    )
    p.add_argument("--device", default=None, help="warp device (default: cuda if present)")
    add_mesh_options(p)
    p.set_defaults(func=cmd_simulate)


def _load_robot(name: str, args=None):
    """The robot ``name`` names (`softsense.robots.resolve_robot`: a library name, a spec
    file, or a mesh file filled as the mesh flags of ``args`` say)."""
    from ..robots.resolve import resolve_robot

    return resolve_robot(name, **(mesh_options(args) if args is not None else {}))


def _robot_colors(robot):
    import numpy as np

    from ..viz.frames import label_colors

    colors = label_colors(robot.group)
    colors[robot.clamped] = np.array([60, 60, 60], np.uint8)
    return colors


def cmd_robots(args) -> int:
    from ..robots.library import ARMS, ROBOTS, make_robot

    rows = []
    for name in ROBOTS:
        r = make_robot(name)
        rows.append(
            {
                "name": name,
                "dim": r.dim,
                "particles": r.num_particles,
                "actuator_groups": r.num_groups,
                "clamped": int(r.clamped.sum()),
                "kind": "arm"
                if name in ARMS
                else ("gripper" if name.startswith("gripper") else "legged"),
                "frequency_hz": r.frequency,
                "size_m": [round(float(e), 3) for e in r.extent],
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(
        f"{'robot':<13}{'dim':>4}{'particles':>11}{'actuators':>11}{'clamped':>9}  kind     size (m)"
    )
    for r in rows:
        size = " x ".join(f"{e:.2f}" for e in r["size_m"])
        print(
            f"{r['name']:<13}{r['dim']:>4}{r['particles']:>11}{r['actuator_groups']:>11}"
            f"{r['clamped']:>9}  {r['kind']:<8} {size}"
        )
    return 0


def cmd_show(args) -> int:
    import imageio.v3 as iio

    from ..sensing.candidates import choose_candidates
    from ..viz.frames import render_frame, view_box

    check_out_file(args.out)
    robot = _load_robot(args.robot, args)
    markers = None
    count = args.candidates
    if count is None:  # the motion profiles' 400, capped for a small robot (a coarse mesh)
        count = min(400, robot.num_particles - len(robot.clamped_indices))
    if count > 0:
        markers = choose_candidates(
            robot.num_particles, count, seed=args.seed, exclude=robot.clamped_indices
        )
    img = render_frame(
        robot.x,
        _robot_colors(robot),
        view_box(robot.x),
        size=args.size,
        ground=0.0,
        radius=max(1, args.size // 256),
        markers=markers,
    )
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(out, img)
    n = 0 if markers is None else len(markers)
    print(
        f"wrote {out}: {robot.name}, {robot.num_particles} particles, {robot.num_groups} "
        f"actuator groups, {n} candidate sensors marked"
    )
    return 0


def cmd_simulate(args) -> int:
    import numpy as np

    from ..sim import as_actuation
    from ..viz.frames import view_box, write_video
    from ..viz.record import color_by, record_rollout

    check_out_file(args.out)
    check_out_file(args.summary, "--summary")
    check_device(args.device)
    robot = _load_robot(args.robot, args)
    # Groups as in `show` (clamped particles dark); other fields through color_by.
    paint = (
        _robot_colors(robot)
        if args.color == "group"
        else color_by(args.color, robot.group, robot.dim)
    )
    model, state = robot.finalize(device=args.device)
    steps = args.steps if args.steps is not None else int(round(2.0 / model.dt))
    act = as_actuation(model, robot.periodic_actuation(steps, model.dt, amplitude=args.amplitude))
    x0 = state.x.numpy()
    lo, edge = view_box(x0, margin=0.6)
    lo[1] = model.ground_height - 0.08 * edge  # keep the ground in view
    legged = not robot.clamped.any()
    rec = record_rollout(
        model,
        state,
        act,
        paint,
        (lo, edge),
        fps=args.fps,
        size=args.size,
        desc=f"simulating {robot.name}",
        follow=legged,
    )
    out = write_video(args.out, rec.frames, fps=args.fps)
    x1 = rec.final.x.numpy()
    free = ~robot.clamped if len(robot.clamped) == model.num_particles else np.ones(len(x1), bool)
    summary = {
        "robot": robot.name,
        "particles": model.num_particles,
        "actuator_groups": model.num_groups,
        "steps": steps,
        "dt_s": model.dt,
        "simulated_s": steps * model.dt,
        "distance_travelled_m": float(x1[:, 0].mean() - x0[:, 0].mean()),
        # At the last step only (a bending arm may be back near rest by then).
        "final_max_displacement_m": float(np.linalg.norm(x1[free] - x0[free], axis=1).max()),
        "max_abs_green_strain": rec.max_abs_strain,
        "wall_time_s": rec.wall_time_s,
        "device": str(model.device),
        "video": str(out),
    }
    summary_path = Path(args.summary) if args.summary else out.with_suffix(".json")
    summary_path.write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))
    print(f"wrote {out} and {summary_path}")
    return 0
