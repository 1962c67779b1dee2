"""``softsense pick``: choose tau sensors by hand on a local web page (the human baseline)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .args import MAX_SECONDS, ROBOT_NAMES, check_device, check_out_file, float_in, int_in


def add_parsers(sub) -> None:
    """Add ``pick`` to ``sub``."""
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
    check_device(args.device)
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
