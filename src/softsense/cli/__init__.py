"""The ``softsense`` command line.

Subcommands:
  demo        simulate the small actuated crawler and write a GIF plus a JSON summary
  robots      list the robot library
  show        draw a robot with its actuator groups and candidate sensors
  simulate    simulate a robot under its default periodic actuation -> video + summary
  pick        a local web page on which a person chooses tau sensors (human baseline)
  data        generate / inspect / verify datasets (Zarr)
  experiment  proprioception grid: robots x budgets x placement methods x seeds
  report      tables, statistics and figures of an experiment folder
  control     walk with a controller that reads only tau sensors through the learned observer
  export      the deployed observer of a finished run (tau-sensor input) as ONNX
  bench sim   simulator throughput (particle-steps/s), forward and forward+backward
  bench train proprioception training throughput and deployed observer latency
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from .args import (
    DATA_KINDS,
    METHOD_NAMES,
    ROBOT_NAMES,
    VERBOSE_ENV,
    Parser,
    check_out_dir,
    check_out_file,
    float_in,
    int_in,
    one_line,
    stdout_broken,
)

# Ranges of the command-line numbers (checked while parsing, before any work starts).
MAX_RES = 1024  # grid nodes per axis of `demo` (memory and time grow as res^2 and res^3)
MAX_STEPS = 10_000_000  # simulation steps of one command
MAX_SECONDS = 600.0  # simulated seconds of one rollout
MAX_FPS = 1000  # video frames per simulated second
MAX_IMAGE = 4096  # picture / video edge in pixels
MAX_COUNT = 1_000_000  # candidates, budgets, seeds, epochs, iterations, ...
MAX_WORKERS = 1024
NONNEG = int_in(0, MAX_COUNT)
POSITIVE = int_in(1, MAX_COUNT)
SEED = int_in(0, 2**32 - 1)
WORKERS = int_in(1, MAX_WORKERS)


def _add_demo(sub) -> None:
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


def _add_bench(sub) -> None:
    p = sub.add_parser("bench", help="speed benchmarks", description="Speed benchmarks.")
    bsub = p.add_subparsers(dest="bench_cmd", required=True, metavar="{sim,train}")
    t = bsub.add_parser(
        "train",
        help="proprioception training frames/s and observer latency",
        description="Training throughput (frames/s, one CPU thread, minibatch 32, 400 "
        "candidates) of the proprioception model while Algorithm 1 sparsifies and with a "
        "fixed placement, and the latency of the deployed tau-sensor observer per frame.",
    )
    t.add_argument("--dim", type=int, choices=(2, 3), default=2)
    t.add_argument("--budget", type=int_in(1, 400), default=5, help="tau of the deployed observer")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    t.set_defaults(func=cmd_bench_train)
    s = bsub.add_parser(
        "sim",
        help="simulator particle-steps per second",
        description="Forward and forward+backward particle-steps per second of the MLS-MPM "
        "simulator on a fixed scene (2D: 128^2 grid, 6,400 particles; 3D: 64^3 grid, "
        "29,791 particles), with the Taichi peer side by side when installed "
        "(pip install 'softsense[bench]'). Compilation is excluded from the timing.",
    )
    s.add_argument("--dim", type=int, choices=(2, 3), default=2)
    s.add_argument("--steps", type=int_in(1, MAX_STEPS), default=200, help="forward steps timed")
    s.add_argument(
        "--backward-steps", type=int_in(1, MAX_STEPS), default=100, help="steps differentiated"
    )
    s.add_argument(
        "--repeats", type=int_in(1, 1000), default=5, help="timed repeats (best is kept)"
    )
    s.add_argument("--no-peer", action="store_true", help="skip the Taichi peer")
    s.add_argument("--device", default=None)
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_bench_sim)


def _check_device(device: str | None) -> None:
    """Raise ValueError unless Warp can run on ``device`` here (None: Warp's default)."""
    if device is None:
        return
    import warp as wp

    from .. import sim  # noqa: F401  (quiets Warp before it initialises)

    found = ", ".join(str(d) for d in wp.get_devices())
    if device.startswith("cuda") and not wp.is_cuda_available():
        raise ValueError(f"--device {device}: CUDA is not available here; devices here: {found}")
    try:
        wp.get_device(device)
    except (RuntimeError, ValueError) as e:
        raise ValueError(f"--device {device}: {e}; devices here: {found}") from None


def cmd_bench_sim(args) -> int:
    _check_device(args.device)
    from ..bench.sim_bench import run_sim_benchmark

    r = run_sim_benchmark(
        dim=args.dim,
        steps=args.steps,
        backward_steps=args.backward_steps,
        repeats=args.repeats,
        peer=not args.no_peer,
        device=args.device,
    )
    ratio = ""
    if "forward_ratio_vs_peer" in r:
        ratio = (
            f"ours / peer: forward {r['forward_ratio_vs_peer']:.2f}x, "
            f"forward+backward {r.get('backward_ratio_vs_peer', float('nan')):.2f}x"
        )
    if args.json:
        print(json.dumps(r, indent=2))
        if ratio:
            print(ratio, file=sys.stderr)
        return 0
    print(f"{r['dim']}D, {r['particles']} particles, grid {r['grid']}, device {r['device']}")
    print(f"  forward            {r['forward_pps']:.3e} particle-steps/s")
    print(
        f"  forward+backward   {r['backward_pps']:.3e} (checkpoint every {r['checkpoint_every']})"
    )
    print(
        f"  10 segments        {r['backward_checkpointed_pps']:.3e} "
        f"(checkpoint every {r['backward_checkpointed_every']})"
    )
    if "peer_forward_pps" in r:
        print(
            f"  peer {r['peer']}: forward {r['peer_forward_pps']:.3e}, "
            f"forward+backward {r['peer_backward_pps']:.3e}"
        )
        print("  " + ratio)
    else:
        print(f"  peer: {r['peer']}" if "peer" in r else "  peer: skipped")
    print(f"  peak RSS {r['peak_rss_mib']:.0f} MiB")
    return 0


def cmd_bench_train(args) -> int:
    from ..bench.train_bench import run_train_benchmark

    r = run_train_benchmark(dim=args.dim, budget=args.budget)
    if args.json:
        print(json.dumps(r, indent=2))
        return 0
    print(f"{r['dim']}D proprioception, {r['candidates']} candidates, batch {r['batch']}, 1 thread")
    print(
        f"  training, sparsifying (all candidates)  {r['train_frames_per_s_sparsify']:.0f} frames/s"
    )
    print(
        f"  training, fixed tau = {r['budget']}                {r['train_frames_per_s_fixed']:.0f} frames/s"
    )
    print(
        f"  deployed observer, one frame            {r['observer_latency_ms_median']:.3f} ms "
        f"median, {r['observer_latency_ms_p99']:.3f} ms p99"
    )
    return 0


def cmd_demo(args) -> int:
    check_out_dir(args.out)
    _check_device(args.device)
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
        description=f"Draw ROBOT ({names}, or a .toml/.yaml spec file) at rest, coloured by "
        "actuator group (grey = passive, dark = clamped), with the candidate sensor particles "
        "marked.",
    )
    p.add_argument("robot", help="library name or robot spec file")
    p.add_argument("--out", default="robot.png", help="PNG to write (default: %(default)s)")
    p.add_argument(
        "--candidates", type=NONNEG, default=400, help="candidate sensors to mark (0: none)"
    )
    p.add_argument("--seed", type=SEED, default=0, help="seed of the candidate choice")
    p.add_argument("--size", type=int_in(16, MAX_IMAGE), default=512, help="image edge in pixels")
    p.set_defaults(func=cmd_show)

    p = sub.add_parser(
        "simulate",
        help="simulate a robot under its default periodic actuation",
        description=f"Simulate ROBOT ({names}, or a spec file) under its default periodic "
        "actuation and write a video (.gif or .mp4) plus a JSON summary (distance travelled, "
        "max strain, wall time).",
    )
    p.add_argument("robot", help="library name or robot spec file")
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
    p.set_defaults(func=cmd_simulate)


def _load_robot(name: str):
    from ..robots.library import ROBOTS, make_robot

    if name in ROBOTS:
        return make_robot(name)
    path = Path(name)
    if path.suffix.lower() in (".toml", ".yaml", ".yml"):
        if not path.exists():
            raise ValueError(f"robot spec file {path} does not exist")
        from ..robots.spec import load_robot_spec

        return load_robot_spec(path)
    raise ValueError(
        f"unknown robot {name!r}; available: {', '.join(ROBOTS)} or a .toml/.yaml spec"
    )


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
    robot = _load_robot(args.robot)
    markers = None
    if args.candidates > 0:
        markers = choose_candidates(
            robot.num_particles, args.candidates, seed=args.seed, exclude=robot.clamped_indices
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
    _check_device(args.device)
    robot = _load_robot(args.robot)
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
        "max_displacement_m": float(np.linalg.norm(x1[free] - x0[free], axis=1).max()),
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


def _add_pick(sub) -> None:
    p = sub.add_parser(
        "pick",
        help="choose tau sensors by hand on a local web page (human baseline)",
        description=f"Serve a web page on 127.0.0.1 (this machine only) that shows ROBOT "
        f"({', '.join(ROBOT_NAMES)}) at rest with its candidate sensor sites (the datasets' 400, "
        "seed 0) and a short video of its motion. The participant clicks exactly N sites and "
        "presses Save; the placement JSON (strategy 'manual') is written to --out, named as "
        "'softsense experiment --manual-dir' expects. Prints the URL to open; by default "
        "opens it in the web browser and exits after the save.",
    )
    p.add_argument("robot", help="library robot name")
    p.add_argument(
        "--budget", type=int_in(1, 400), required=True, help="N, the sensors to choose (tau)"
    )
    p.add_argument("--out", default=None, help="placement JSON to write (default: ROBOT-tauN.json)")
    p.add_argument(
        "--port",
        type=int_in(0, 65535),
        default=0,
        help="port on 127.0.0.1, 0 to 65535 (default: 0, any free)",
    )
    p.add_argument(
        "--participant", default=None, help="name or ID stored in the placement's settings"
    )
    p.add_argument("--no-browser", action="store_true", help="only print the URL")
    p.add_argument(
        "--exit-after-save",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="stop serving once a placement is saved (default: on)",
    )
    p.add_argument(
        "--timeout",
        type=float_in(0.0),
        default=7200.0,
        help="stop after this many seconds without a save (0: never; default: %(default)s)",
    )
    p.add_argument(
        "--seconds",
        type=float_in(0.0, MAX_SECONDS),
        default=None,
        help="simulated seconds of the motion video (default: one actuation period, "
        "0.5 s to 1 s; 0: no video)",
    )
    p.add_argument("--device", default=None, help="warp device (default: cuda if present)")
    p.set_defaults(func=cmd_pick)


def cmd_pick(args) -> int:
    from ..viz.pick import default_out, serve_picker

    out = Path(args.out) if args.out else default_out(args.robot, args.budget)
    check_out_file(out)
    from ..robots.library import ROBOTS

    if args.robot not in ROBOTS:
        raise ValueError(f"unknown robot {args.robot!r}; pick takes one of {', '.join(ROBOTS)}")
    if args.port:
        _check_port_free(args.port)
    _check_device(args.device)
    if out.exists():
        print(f"softsense: note: {out} exists and will be overwritten on save", file=sys.stderr)
    print(f"preparing {args.robot}: candidate sites and a motion video...", file=sys.stderr)
    try:
        server = serve_picker(
            args.robot,
            args.budget,
            out,
            port=args.port,
            open_browser=not args.no_browser,
            participant=args.participant,
            exit_after_save=args.exit_after_save,
            timeout_s=args.timeout if args.timeout > 0 else None,
            motion_s=args.seconds,
            device=args.device,
            progress=True,
        )
    except OSError as e:
        if e.filename is not None:
            raise
        raise ValueError(f"cannot serve on 127.0.0.1:{args.port}: {e.strerror or e}") from None
    print(f"open {server.url} to choose {args.budget} sensors on {args.robot} (Ctrl-C stops)")
    sys.stdout.flush()
    try:
        server.wait()
    except KeyboardInterrupt:
        print("stopped", file=sys.stderr)
    finally:
        server.stop()
    if server.saved:
        print(f"wrote {out}")
        return 0
    if server.timed_out:
        print(f"softsense: no placement saved within {args.timeout:g} s", file=sys.stderr)
    return 1


def _check_port_free(port: int) -> None:
    """Raise ValueError if nothing can listen on 127.0.0.1:``port`` (in use, or privileged)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError as e:
            raise ValueError(
                f"--port {port}: cannot listen on 127.0.0.1:{port} ({e.strerror or e}); "
                "choose another port or 0 for any free one"
            ) from None


def _add_data(sub) -> None:
    p = sub.add_parser(
        "data",
        help="generate, inspect and verify datasets",
        description="Datasets stored as Zarr (one simulation per chunk).",
    )
    dsub = p.add_subparsers(dest="data_cmd", required=True, metavar="{generate,inspect,verify}")
    g = dsub.add_parser(
        "generate",
        help="generate (or resume generating) a dataset",
        description="Generate dataset KIND into PATH. Interrupting at any moment and running the "
        "same command again resumes and ends with exactly the dataset an uninterrupted run "
        "gives. Kinds: grasp-shape (4 classes: square, diamond, triangle, no object), "
        "grasp-stiffness (ball, E log-uniform in [1e3, 1e6] Pa), motion (gradient-based "
        "optimisation of a sinusoid controller of --robot; every iteration of every restart "
        "is stored).",
    )
    g.add_argument("kind", choices=DATA_KINDS, help="motion, grasp-shape or grasp-stiffness")
    g.add_argument(
        "--robot",
        default=None,
        help="motion: the robot (biped2d, arm2d, ...); grasp: gripper2d (default)",
    )
    g.add_argument(
        "--profile", default="quick", help="smoke, quick or paper (default: %(default)s)"
    )
    g.add_argument("--out", required=True, help="store path (a folder)")
    g.add_argument("--seed", type=SEED, default=0, help="base seed; item i uses (seed, i)")
    g.add_argument("--workers", type=WORKERS, default=None, help="processes (default: CPU cores)")
    g.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run on Ray: a cluster address, 'auto' or 'local' (the store path must "
        "be visible to every node)",
    )
    g.set_defaults(func=cmd_data_generate)
    i = dsub.add_parser(
        "inspect",
        help="summary and a picture of a dataset",
        description="Print a JSON summary of PATH and write a picture.",
    )
    i.add_argument("path")
    i.add_argument("--picture", default=None, help="PNG to write (default: PATH.png)")
    i.set_defaults(func=cmd_data_inspect)
    v = dsub.add_parser(
        "verify",
        help="check schema, shapes, finiteness and checksums",
        description="Check PATH without modifying it; exit 1 on any problem.",
    )
    v.add_argument("path")
    v.set_defaults(func=cmd_data_verify)


def cmd_data_generate(args) -> int:
    check_out_dir(args.out)
    from ..data import generate

    if args.kind.startswith("grasp") and args.robot not in (None, "gripper2d"):
        raise ValueError(f"grasp datasets use the gripper2d robot, got --robot {args.robot}")
    store = generate(
        args.kind,
        args.out,
        profile=args.profile,
        seed=args.seed,
        workers=args.workers,
        robot=args.robot,
        ray=args.ray,
    )
    done = int(store.done_mask().sum())
    print(f"{store.path}: {args.kind}, {done}/{store.items} items")
    return 0


def cmd_data_inspect(args) -> int:
    check_out_file(args.picture, "--picture")
    from ..data.inspect import picture, summarize

    summary = summarize(args.path)
    png = picture(args.path, args.picture or str(Path(args.path).with_suffix(".png")))
    print(json.dumps(summary, indent=2))
    print(f"wrote {png}")
    return 0


def cmd_data_verify(args) -> int:
    from ..data import DatasetError, verify

    try:
        report = verify(args.path)
    except DatasetError as e:
        print(f"softsense: verify failed: {e}", file=sys.stderr)
        return 1
    print(json.dumps(report, indent=2))
    return 0


def _add_experiment(sub) -> None:
    p = sub.add_parser(
        "experiment",
        help="run an experiment grid (tasks x robots x budgets x methods x seeds)",
        description="For every problem (proprioception on each of --robots, or a tactile "
        "task on gripper2d): generate (or reuse) its dataset, then train the task's network "
        "on every placement method x budget x seed (and the full sensor set once per seed as "
        "the reference), writing one folder per run under OUT/runs. "
        "Finished runs are skipped and unfinished ones resume, so rerunning the same command "
        "after an interruption continues the grid. Ends by writing OUT/report.md and "
        "printing the Table I-style table.",
    )
    p.add_argument("--robots", nargs="+", default=["elephant2d"], help="library robots")
    p.add_argument("--budgets", nargs="+", type=POSITIVE, default=[4, 5, 6], help="tau values")
    p.add_argument(
        "--methods",
        nargs="+",
        default=["learned", "random", "qr", "variance", "farthest_point", "full"],
        help=f"placement methods, of: {', '.join(METHOD_NAMES)}",
    )
    p.add_argument("--seeds", type=POSITIVE, default=5, help="seeds 0..N-1 per cell")
    p.add_argument(
        "--profile", default="quick", help="motion dataset profile (smoke, quick, paper)"
    )
    p.add_argument("--out", default="experiment", help="output folder (default: %(default)s)")
    p.add_argument("--data-dir", default=None, help="where datasets live (default: OUT/data)")
    p.add_argument(
        "--manual-dir", default=None, help="folder of <robot>-tau<N>.json human placements"
    )
    p.add_argument("--workers", type=WORKERS, default=None, help="processes (default: CPU cores)")
    p.add_argument("--ray", default=None, metavar="ADDRESS", help="run on Ray: address/auto/local")
    p.add_argument(
        "--tasks",
        nargs="+",
        default=["proprioception"],
        help="proprioception (on --robots), grasp-shape, grasp-stiffness (on gripper2d)",
    )
    p.add_argument(
        "--epochs",
        type=NONNEG,
        default=None,
        help="fine-tuning epochs once the learned placement is fixed (task default); every "
        "fixed placement trains warmup + max-sparsify + this many, a learned run's most",
    )
    p.add_argument("--max-sparsify-epochs", type=NONNEG, default=None, help="(task default)")
    p.add_argument("--warmup-epochs", type=NONNEG, default=10)
    p.add_argument(
        "--w-s", type=float_in(0.0), default=None, help="sparsity weight w_s (task default)"
    )
    p.add_argument(
        "--estimator", default="straight_through", help="paper, straight_through, concrete"
    )
    p.add_argument(
        "--rounding",
        default="greedy",
        choices=["greedy", "theta"],
        help="how Algorithm 1 completes a rounding with fewer than tau sensors: greedy (each "
        "added sensor is the one the phase-1 network reads best, scored on training data) "
        "or theta (the most probable); default: %(default)s",
    )
    p.add_argument(
        "--noise",
        type=float_in(0.0),
        default=0.0,
        help="Gaussian read noise, fraction of each channel's std (paper Table IV: 0.01)",
    )
    p.add_argument(
        "--frame-stride",
        type=POSITIVE,
        default=1,
        help="tactile tasks: the LSTM reads every k-th frame of a grasp, the last included "
        "(default %(default)s: all; a learned run's phase 1 costs k times less)",
    )
    p.add_argument(
        "--reading-scale",
        default=None,
        choices=["channel", "sensor"],
        help="standardise the readings per channel over all sensors, or each sensor on its "
        "own (task default: channel for proprioception, sensor for the tactile tasks; "
        "sensor is tactile-only)",
    )
    p.add_argument("--no-report", action="store_true", help="skip writing the report")
    p.set_defaults(func=cmd_experiment)
    r = sub.add_parser(
        "report",
        help="write report.md / report.html of an experiment folder (or one run folder)",
        description="Tables (Table I / III style), paired t-tests, gap closed, convergence "
        "curves, theta evolution, placements, sensor contributions and latent traversals of "
        "every finished run under DIR, written to DIR/report.md and DIR/report.html. Runs "
        "whose files cannot be read are listed in the report's 'Skipped runs' section.",
    )
    r.add_argument(
        "dir",
        help="experiment folder (softsense experiment --out), its runs/ folder, or any "
        "folder below it down to one run folder",
    )
    r.set_defaults(func=cmd_report)


def cmd_experiment(args) -> int:
    check_out_dir(args.out)
    check_out_dir(args.data_dir, "--data-dir")
    from ..experiments import GridConfig, run_grid

    grid = GridConfig(
        robots=args.robots,
        budgets=args.budgets,
        methods=args.methods,
        seeds=args.seeds,
        profile=args.profile,
        out=args.out,
        data_dir=args.data_dir,
        manual_dir=args.manual_dir,
        tasks=args.tasks,
        run={
            "epochs": args.epochs,
            "max_sparsify_epochs": args.max_sparsify_epochs,
            "warmup_epochs": args.warmup_epochs,
            "w_s": args.w_s,
            "estimator": args.estimator,
            "noise": args.noise,
            "rounding": args.rounding,
            "frame_stride": args.frame_stride,
            "reading_scale": args.reading_scale,
        },
    )
    run_grid(grid, workers=args.workers, ray=args.ray)
    if not args.no_report:
        return cmd_report(argparse.Namespace(dir=args.out))
    return 0


def cmd_report(args) -> int:
    from ..experiments.report import format_table, no_runs_message, write_report
    from ..experiments.stats import load_runs

    records = load_runs(args.dir) if Path(args.dir).is_dir() else []
    if not records:
        raise ValueError(no_runs_message(args.dir))
    path = write_report(args.dir)
    print(format_table(records))
    print(f"report: {path} (and {Path(path).with_suffix('.html')})")
    return 0


def _add_export(sub) -> None:
    p = sub.add_parser(
        "export",
        help="export a finished run's deployed observer (ONNX) + its placement",
        description="Export the observer of the finished run folder RUN as it runs on the "
        "robot: it reads the raw readings of the tau placed sensors only (batch, tau, 2 d; "
        "strain diagonal then strain-rate diagonal, sensors in ascending candidate order) and "
        "returns the body state (batch, N_t, 2 d: positions relative to the centre of mass in "
        "m, then velocities relative to its velocity in m/s) and the latent mean. Writes "
        "OUT/observer.onnx, OUT/placement.json and OUT/observer.json (inputs, outputs, units, "
        "sensor indices and rest positions). Needs pip install 'softsense[export]'.",
    )
    p.add_argument("run", help="finished run folder (OUT/runs/<robot>/<method>/tau<N>/seed<S>)")
    p.add_argument("--format", default="onnx", help="export format; only onnx (the default)")
    p.add_argument("--out", default=None, help="output folder (default: RUN/export)")
    p.set_defaults(func=cmd_export)


def cmd_export(args) -> int:
    from ..experiments.export import export

    run = Path(args.run)
    if not run.is_dir():
        raise ValueError(f"run folder {run} does not exist (give OUT/runs/.../seed<S>)")
    out = Path(args.out) if args.out is not None else run / "export"
    check_out_dir(out)
    try:
        info = export(args.run, args.format, out)
    except ImportError as e:  # the optional extra is not installed
        print(f"softsense: export failed: {e}", file=sys.stderr)
        return 1
    readings = info["inputs"][0]
    shapes = ", ".join(f"{o['name']} {o['shape']}" for o in info["outputs"])
    print(
        f"{args.run}: {info['robot']} {info['method']} tau={info['budget']}, sensors "
        f"{readings['sensor_indices']}"
    )
    print(f"  input readings {readings['shape']} -> {shapes} ({info['exporter']} exporter)")
    for name in ("observer.onnx", "placement.json", "observer.json"):
        print(f"wrote {out / name}")
    return 0


def _add_control(sub) -> None:
    p = sub.add_parser(
        "control",
        help="closed-loop walking from tau sensors through the learned observer",
        description="Train proprioception on ROBOT with a learned placement of --sensors "
        "sensors (or reuse it), freeze its encoder as the observer, and optimise, through the "
        "differentiable simulator, a small MLP from the 8-d latent to the actuation, so the "
        "robot walks towards +x. Compared with a blind controller (constant input) and the "
        "open-loop sinusoid controller at the same number of iterations. Writes "
        "OUT/control.json, closed_loop.gif, latent.png and distance.png.",
    )
    p.add_argument("robot", help="a legged library robot (biped2d, elephant2d, ...)")
    p.add_argument("--sensors", type=int_in(1, 400), default=20, help="tau (default: %(default)s)")
    p.add_argument("--out", default="control-output", help="output folder (default: %(default)s)")
    p.add_argument(
        "--seconds",
        type=float_in(0.0, MAX_SECONDS, lo_open=True),
        default=0.5,
        help="simulated time per rollout",
    )
    p.add_argument(
        "--iterations", type=POSITIVE, default=30, help="gradient iterations per controller"
    )
    p.add_argument(
        "--interval",
        type=float_in(0.0, MAX_SECONDS, lo_open=True),
        default=0.03,
        help="control interval in s: each command sets this long a stretch of actuation "
        "(default %(default)s; with the line hold 30 ms walked biped2d furthest, see "
        "docs/results.md)",
    )
    p.add_argument(
        "--lr", type=float_in(0.0, lo_open=True), default=0.01, help="Adam learning rate of the MLP"
    )
    p.add_argument(
        "--truncate",
        type=NONNEG,
        default=4,
        help="backpropagate through at most this many control intervals (0: the whole walk; "
        "the walk is chaotic in the weights, see docs/results.md); default %(default)s",
    )
    p.add_argument(
        "--imitation-noise",
        type=float_in(0.0),
        default=0.2,
        help="the closed loop starts from an imitation of the open-loop gait fitted on latents "
        "with this much Gaussian noise (fraction of each latent's std; 0: exact fit); "
        "default %(default)s",
    )
    p.add_argument(
        "--hold",
        choices=("step", "ramp", "line"),
        default="line",
        help="how the actuators follow each command: step (held constant over the interval), "
        "ramp (linear from the last command, reached at the interval's end) or line (the "
        "controller sets each interval's start and end value: a line segment without lag); "
        "default %(default)s",
    )
    p.add_argument("--profile", default="quick", help="motion dataset profile for the observer")
    p.add_argument("--data", default=None, help="existing motion dataset (default: OUT/data/...)")
    p.add_argument("--workers", type=WORKERS, default=None, help="data generation processes")
    p.set_defaults(func=cmd_control)


def cmd_control(args) -> int:
    check_out_dir(args.out)
    from ..control.run import run_control

    summary = run_control(
        args.robot,
        args.sensors,
        args.out,
        seconds=args.seconds,
        iterations=args.iterations,
        interval_s=args.interval,
        lr=args.lr,
        data=args.data,
        workers=args.workers,
        profile=args.profile,
        truncate=args.truncate or None,
        imitation_noise=args.imitation_noise,
        hold=args.hold,
    )
    print(f"{'controller':<14}{'distance (cm)':>14}")
    for name, c in summary["controllers"].items():
        print(f"{name:<14}{100 * c['final_distance_m']:>14.2f}")
    print(f"wrote {Path(args.out) / 'control.json'}, closed_loop.gif, latent.png, distance.png")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``softsense`` parser; cheap to build (imports neither Warp, PyTorch nor robots)."""
    from .. import __version__

    parser = Parser(
        prog="softsense",
        description="softsense: where to put tau strain sensors on a soft robot, and the model "
        "that reads them. Differentiable MLS-MPM simulation (Warp) + learning (PyTorch).",
    )
    parser.add_argument("--version", action="version", version=f"softsense {__version__}")
    parser.add_argument(
        "--verbose",
        action="store_true",
        help="show Warp's own output (banner, module loads, CUDA driver warning); the same as "
        "SOFTSENSE_VERBOSE=1",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_demo(sub)
    _add_robot_commands(sub)
    _add_pick(sub)
    _add_data(sub)
    _add_experiment(sub)
    _add_control(sub)
    _add_export(sub)
    _add_bench(sub)
    return parser


def _error(message: str) -> int:
    print(f"softsense: error: {one_line(message)}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Run one ``softsense`` command; returns the exit code.

    0: done. 2: a user mistake (bad argument, unusable path, settings too large for memory),
    reported on one stderr line before any work starts where it can be checked up front.
    130: interrupted (Ctrl-C). 141: stdout was closed by its reader (``softsense ... | head``).
    Any other exception is a bug and keeps its traceback (exit 1).
    """
    try:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as e:  # --help, --version, or a parse error printed on one line
            sys.stdout.flush()
            return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
        return _run(args)
    except BrokenPipeError:
        return stdout_broken()


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    """``softsense: warning: MESSAGE`` (Python's default adds the file, line and source)."""
    return f"softsense: warning: {one_line(str(message))}\n"


def _run(args: argparse.Namespace) -> int:
    import warnings

    previous = os.environ.get(VERBOSE_ENV)
    if args.verbose:
        os.environ[VERBOSE_ENV] = "1"  # read when softsense.sim is imported; workers inherit it
        _reconfigure_warp()
    formatwarning = warnings.formatwarning
    if not args.verbose:
        warnings.formatwarning = _one_line_warning
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()
        return code
    except BrokenPipeError:
        raise
    except ValueError as e:  # bad input: say what was wrong, no traceback
        return _error(str(e))
    except MemoryError:
        return _error(
            f"not enough memory for softsense {args.command} with these settings; choose "
            "smaller sizes (see --help)"
        )
    except OSError as e:
        if e.filename is None:  # not about a path the user gave: a bug, keep the traceback
            raise
        where = e.filename if e.filename2 is None else f"{e.filename} -> {e.filename2}"
        return _error(f"{where}: {e.strerror or e}")
    except KeyboardInterrupt:
        print("softsense: interrupted", file=sys.stderr)
        return 130
    finally:
        warnings.formatwarning = formatwarning
        if args.verbose:
            if previous is None:
                os.environ.pop(VERBOSE_ENV, None)
            else:
                os.environ[VERBOSE_ENV] = previous
            _reconfigure_warp()


def _reconfigure_warp() -> None:
    """Apply ``SOFTSENSE_VERBOSE`` again if this process has imported the simulator already."""
    if "softsense.sim" in sys.modules:
        from ..sim.warp_config import configure

        configure()
