"""``softsense control``: closed-loop walking from tau sensors through the learned observer."""

from __future__ import annotations

import argparse
import textwrap
from pathlib import Path

from .args import MAX_SECONDS, NONNEG, POSITIVE, SEED, WORKERS, check_out_dir, float_in, int_in


def _scenario_names(text: str) -> list[str]:
    """``--scenarios`` as a list of names (``["all"]`` for all); an argparse error (one line,
    exit 2) names an unknown one."""
    from ..experiments.control_scenarios import parse_names

    try:
        return parse_names(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _scenario_list() -> str:
    """The epilog of ``softsense control --help``: the suite, one scenario a line."""
    from ..experiments.control_scenarios import SCENARIOS

    width = max(len(n) for n in SCENARIOS)
    lines = [f"  {n:<{width}}  {s.description}" for n, s in SCENARIOS.items()]
    return "scenarios (--scenarios, see docs/control.md):\n" + "\n".join(lines)


def add_parsers(sub) -> None:
    """Add ``control`` to ``sub``."""
    p = sub.add_parser(
        "control",
        help="closed-loop walking from tau sensors through the learned observer",
        # Raw text (pre-wrapped here) so that the epilog lists one scenario a line.
        description=textwrap.fill(
            "Train proprioception on ROBOT with a learned placement of --budget "
            "(tau) sensors (or reuse it), freeze its encoder as the observer, and optimise, "
            "through the differentiable simulator, a small MLP from the 8-d latent to the "
            "actuation, so the robot walks towards +x. Compared with a blind controller "
            "(constant input) and the open-loop sinusoid controller at the same number of "
            "iterations. Writes OUT/control.json, closed_loop.gif, latent.png, distance.png "
            "and controllers.pt; with --scenarios, then the disturbance suite's "
            "OUT/scenarios.json, scenarios.md and scenarios/NAME.gif.",
            width=78,
        ),
        epilog=_scenario_list(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("robot", help="a legged library robot (biped2d, elephant2d, ...)")
    p.add_argument(
        "--budget",
        type=int_in(1, 400),
        default=20,
        help="tau, the number of sensors (default: %(default)s; --sensors, its old name, "
        "still works)",
    )
    # The old name of --budget: accepted, not listed (SUPPRESS: no default of its own).
    p.add_argument(
        "--sensors", dest="budget", type=int_in(1, 400), default=argparse.SUPPRESS,
        help=argparse.SUPPRESS,
    )  # fmt: skip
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
    p.add_argument(
        "--scenarios",
        type=_scenario_names,
        default=None,
        metavar="NAMES",
        help="after the experiment (its finished parts reused), walk the three controllers in "
        "these disturbance scenarios: 'all' or names separated by commas (listed below)",
    )
    p.add_argument(
        "--scenario-seeds",
        type=int_in(1, 100),
        default=3,
        help="seeds 0..N-1 of every scenario with random parts (the pushes); default %(default)s",
    )
    p.add_argument(
        "--train-scenarios",
        type=_scenario_names,
        default=None,
        metavar="NAMES",
        help="train all three controllers by domain randomisation on these scenarios: 'all' "
        "(every scenario for the robot but long-2s) or names separated by commas; each "
        "iteration optimises the mean distance over --train-draws realisations (default: "
        "the training scene only)",
    )
    p.add_argument(
        "--train-draws",
        type=int_in(1, 1000),
        default=None,
        metavar="K",
        help="realisations per iteration, dealt from a seeded deck of the --train-scenarios "
        "(default: one of each scenario per iteration)",
    )
    p.add_argument(
        "--profile",
        default="quick",
        help="motion dataset profile for the observer (default %(default)s; heldout-disturbed: "
        "18 restarts, each walked in one scenario of the suite, see docs/data.md)",
    )
    p.add_argument("--data", default=None, help="existing motion dataset (default: OUT/data/...)")
    p.add_argument(
        "--seed",
        type=SEED,
        default=0,
        help="the run's seed: the observer's training, the controllers' starts, the imitation "
        "and the --train-scenarios draws (the dataset keeps its own seed 0); default %(default)s",
    )
    p.add_argument("--workers", type=WORKERS, default=None, help="data generation processes")
    p.set_defaults(func=cmd_control)


def cmd_control(args) -> int:
    check_out_dir(args.out)
    if args.train_draws is not None and args.train_scenarios is None:
        raise ValueError("--train-draws needs --train-scenarios (the scenarios to draw from)")
    if args.scenarios is not None or args.train_scenarios is not None:
        from ..experiments.control_scenarios import select, training_scenarios
        from ..robots import make_robot

        dim = make_robot(args.robot).dim
        if args.scenarios is not None:
            select(args.scenarios, dim)  # before any work: a 2D/3D mismatch
        if args.train_scenarios is not None:
            training_scenarios(args.train_scenarios, dim)  # and long-2s, not trained in
    from ..experiments.control_run import run_control

    summary = run_control(
        args.robot,
        args.budget,
        args.out,
        seconds=args.seconds,
        iterations=args.iterations,
        interval_s=args.interval,
        lr=args.lr,
        data=args.data,
        workers=args.workers,
        seed=args.seed,
        profile=args.profile,
        truncate=args.truncate or None,
        imitation_noise=args.imitation_noise,
        hold=args.hold,
        reuse_controllers=args.scenarios is not None,
        train_scenarios=args.train_scenarios,
        train_draws=args.train_draws,
    )
    print(f"{'controller':<14}{'distance (cm)':>14}")
    for name, c in summary["controllers"].items():
        print(f"{name:<14}{100 * c['final_distance_m']:>14.2f}")
    print(f"wrote {Path(args.out) / 'control.json'}, closed_loop.gif, latent.png, distance.png")
    if args.scenarios is not None:
        from ..experiments.control_scenarios import scenarios_of_run

        scenarios_of_run(args.out, args.scenarios, range(args.scenario_seeds))
        print((Path(args.out) / "scenarios.md").read_text())
        print(f"wrote {Path(args.out) / 'scenarios.json'}, scenarios.md, scenarios/*.gif")
    return 0
