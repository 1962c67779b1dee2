"""``softsense data generate``, ``inspect`` and ``verify``: datasets stored as Zarr."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .args import DATA_KINDS, SEED, WORKERS, check_out_dir, check_out_file
from .sim import MESH_FLAGS, add_mesh_options, mesh_options


def add_parsers(sub) -> None:
    """Add ``data`` with its ``generate``, ``inspect`` and ``verify`` subcommands to ``sub``."""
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
        "is stored). --robot is a library robot or your own: a .toml/.yaml spec file or an "
        ".stl/.obj/.ply mesh (with --spacing); resuming a store with another robot refuses.",
    )
    g.add_argument("kind", choices=DATA_KINDS, help="motion, grasp-shape or grasp-stiffness")
    g.add_argument(
        "--robot",
        default=None,
        help="motion: a library robot (biped2d, arm2d, ...), a robot spec file (.toml, "
        ".yaml) or a mesh file (.stl, .obj, .ply; see the mesh flags); grasp: gripper2d "
        "(default)",
    )
    g.add_argument(
        "--profile",
        default="quick",
        help="smoke, quick or paper; motion also heldout (18 restarts, varied controllers, for "
        "splits by restart), heldout-large (48) and heldout-disturbed (heldout, each restart "
        "walked in one scenario of the disturbance suite; walking robots) (default: %(default)s)",
    )
    g.add_argument(
        "--objective",
        default=None,
        metavar="NAME",
        help="motion: what the controllers are optimised for: free robots walk +x "
        "(locomotion), walk -x, raise, stay; clamped robots reach, reach low; every robot "
        "explore (default: the robot's first; with heldout every restart has it)",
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
    add_mesh_options(g)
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

    # Only motion datasets take --robot; the grasp kinds build gripper2d (data/grasp.py).
    if args.kind != "motion" and args.robot not in (None, "gripper2d"):
        raise ValueError(f"grasp datasets use the gripper2d robot, got --robot {args.robot}")
    options = mesh_options(args)
    robot = args.robot
    if options:  # a mesh robot: built here, with its flags (a wrong use is refused there)
        if args.kind != "motion" or robot is None:
            flags = ", ".join(f for f, kw in MESH_FLAGS.items() if kw in options)
            raise ValueError(f"{flags} fill a mesh --robot of a motion dataset")
        from ..robots.resolve import resolve_robot

        robot = resolve_robot(robot, **options)
    store = generate(
        args.kind,
        args.out,
        profile=args.profile,
        seed=args.seed,
        workers=args.workers,
        robot=robot,
        ray=args.ray,
        objective=args.objective,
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
