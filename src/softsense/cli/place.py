"""``softsense place ROBOT --budget N --out DIR``: where one robot should carry N sensors."""

from __future__ import annotations

import json

from .args import POSITIVE, ROBOT_NAMES, WORKERS, check_out_dir, checked_type, flag_of, int_in
from .sim import add_mesh_options, mesh_options

#: The training flags ``place`` offers (the `RunSettings` fields of the same names) and what
#: they count; every other training setting keeps its default (``softsense experiment`` has
#: a flag for each).
TRAINING_FLAGS = {
    "epochs": "fine-tuning epochs of the learned placement once it is fixed (Algorithm 1's "
    "phase 2); random and QR train warmup + max-sparsify + this many",
    "warmup_epochs": "Algorithm 1's warm-up epochs (all sensors on)",
    "max_sparsify_epochs": "Algorithm 1's phase 1 rounds after at most this many epochs",
}


def add_parsers(sub) -> None:
    """Add ``place`` to ``sub``."""
    from dataclasses import fields

    from ..experiments.config import RunSettings
    from ..experiments.tasks import TASKS

    p = sub.add_parser(
        "place",
        help="where a robot (library, spec or mesh) should carry N sensors: data, grid, answer",
        description="Answer 'where should ROBOT carry its N strain sensors, and what model "
        "reads them?' in three resumable phases: (1) motion data into DIR/data/"
        "<name>-motion-<profile>.zarr; (2) an experiment grid into DIR/grid: Algorithm 1 "
        "(learned) against random and QR placements at budget N, seeds 0..K-1, with the "
        "reference predictors, split by restart (the default profile heldout has 18 "
        "restarts; smoke has 2 and is split by trajectory); (3) the answer: of the learned "
        "runs, the one with the lowest validation error (never the test error) gives "
        "DIR/placement.json (N particle indices and rest positions in m, the run's "
        "validation and test errors), DIR/placement.png, DIR/report.md and DIR/report.html "
        "(the comparison on held-out motions: mean +- std over seeds, p-values) and "
        "DIR/observer/ (the deployed observer, ONNX). Rerunning the same command after an "
        "interruption resumes (finished runs are not retrained); another ROBOT, budget, "
        "objective, profile, seeds or training setting in the same DIR is refused (choose "
        "another --out). --workers may change between runs.",
    )
    p.add_argument(
        "robot",
        metavar="ROBOT",
        help=f"a library robot ({', '.join(r for r in ROBOT_NAMES if r != 'gripper2d')}), a robot spec "
        "(.toml/.yaml/.yml) or a mesh (.stl/.obj/.ply, with --spacing)",
    )
    p.add_argument(
        "--budget",
        type=POSITIVE,
        metavar="N",
        required=True,
        help="N, the number of sensors, 1 to the robot's candidate sensors (the profile's "
        "count, or its unclamped particles if fewer) (required)",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder DIR (required)")
    p.add_argument(
        "--objective",
        default=None,
        metavar="NAME",
        help="what the motion data's controllers are optimised for: free robots walk +x "
        "(locomotion), walk -x, raise, stay; clamped robots reach, reach low; every robot "
        "explore (default: the profile's; heldout cycles through the robot's objectives)",
    )
    p.add_argument(
        "--profile",
        default="heldout",
        help="motion profile: heldout (18 restarts, split by restart), heldout-large, smoke "
        "(tiny, for tests: split by trajectory), quick or paper (default: %(default)s)",
    )
    p.add_argument(
        "--seeds", type=int_in(1), default=3, help="seeds 0..K-1 per method (default: %(default)s)"
    )
    p.add_argument(
        "--workers", type=WORKERS, default=None, help="processes (default: one per CPU core)"
    )
    by_name = {f.name: f for f in fields(RunSettings)}
    defaults = TASKS["proprioception"].defaults  # what a None default stands for
    for name, text in TRAINING_FLAGS.items():
        f = by_name[name]
        shown = defaults.get(name) if f.default is None else f.default
        p.add_argument(
            flag_of(name),
            dest=name,
            default=f.default,
            type=checked_type(f.metadata["bounds"]),
            help=f"{text} (default: {shown})",
        )
    add_mesh_options(p)
    p.set_defaults(func=cmd_place)


def cmd_place(args) -> int:
    """Run `softsense.experiments.place.place` with the parsed flags; print the answer's
    robot, budget, chosen seed, particle indices and test error as one JSON line."""
    check_out_dir(args.out)
    from ..experiments.config import RunSettings
    from ..experiments.place import place

    run = RunSettings(**{name: getattr(args, name) for name in TRAINING_FLAGS})
    answer = place(
        args.robot,
        args.budget,
        args.out,
        objective=args.objective,
        profile=args.profile,
        seeds=args.seeds,
        run=run,
        workers=args.workers,
        **mesh_options(args),
    )
    print(
        json.dumps(
            {k: answer[k] for k in ("robot", "budget", "seed", "particle_indices", "test_error")}
        )
    )
    return 0
