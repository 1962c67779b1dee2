"""The paper's seven morphologies (Spielberg et al., Sections III and V), as parametric builders.

All sizes are in metres for a 1 m domain; 2D robots use a particle spacing of 1/256 m (a 128^2
grid, 2 particles per cell per axis) and 3D robots 1/128 m (a 64^3 grid). Actuators are
muscles with fibers along the limb, split into halves (front/back or left/right) so that
alternating contraction bends the limb. Each robot carries default phases and a frequency for
its periodic actuation (`Robot.periodic_actuation`) under which legged robots walk and arms
swing; the gait optimisation of the dataset issue improves on these.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .builder import Material, Robot, RobotBuilder
from .shapes import Box

SPACING_2D = 1.0 / 256
SPACING_3D = 1.0 / 128
PI = np.pi


def _split_leg_2d(
    rb: RobotBuilder, x0: float, width: float, height: float, y0: float, groups: tuple[int, int]
) -> None:
    """A 2D leg [x0, x0 + width] x [y0, y0 + height] as two vertical muscles (left, right)."""
    half = width / 2
    rb.add(Box((x0, y0), (x0 + half, y0 + height)), group=groups[0], fiber=(0, 1))
    rb.add(Box((x0 + half, y0), (x0 + width, y0 + height)), group=groups[1], fiber=(0, 1))


def biped2d(
    body_length: float = 0.32,
    body_height: float = 0.08,
    leg_length: float = 0.12,
    leg_width: float = 0.08,
    E: float = 5e4,
    spacing: float = SPACING_2D,
) -> Robot:
    """A two-legged walker: a body on two legs, each leg two vertical muscles (4 groups).

    Groups 0/1: rear leg left/right halves, 2/3: front leg. The halves of a leg push in
    antiphase and the rear leg leads the front by a quarter period, so the default 4 Hz
    actuation walks the biped towards -x.
    """
    rb = RobotBuilder("biped2d", 2, spacing, Material(E=E), frequency=4.0, amplitude=0.5)
    rb.add(Box((0, leg_length), (body_length, leg_length + body_height)))
    _split_leg_2d(rb, 0.0, leg_width, leg_length, 0.0, (0, 1))
    _split_leg_2d(rb, body_length - leg_width, leg_width, leg_length, 0.0, (2, 3))
    return rb.build(
        phases=[PI / 2, 3 * PI / 2, 0.0, PI],
        meta=dict(body_length=body_length, leg_length=leg_length, E=E),
    )


def arm2d(
    height: float = 0.32,
    width: float = 0.1,
    segments: int = 4,
    base: float = 0.03,
    E: float = 2e5,
    spacing: float = SPACING_2D,
) -> Robot:
    """A fixed-base arm: a vertical column clamped over its bottom ``base`` metres, with
    ``segments`` segments of left/right vertical muscles (2 * segments groups; group 2k is the
    left half of segment k from the base). The default 1.5 Hz actuation contracts the left and
    right halves in antiphase, so the arm swings from side to side.

    The default E = 200 kPa keeps the column below its self-weight buckling length
    (1.99 (E I / (rho g A))^(1/3) = 0.51 m for the default 10 cm width).
    """
    if segments < 1:
        raise ValueError(f"segments must be >= 1, got {segments}")
    rb = RobotBuilder(
        "arm2d", 2, spacing, Material(E=E), frequency=1.5, amplitude=0.6, actuation_strength=6e4
    )
    seg = (height - base) / segments
    for k in range(segments):
        y0 = base + k * seg
        _split_leg_2d(rb, 0.0, width, seg, y0, (2 * k, 2 * k + 1))
    rb.add(Box((0, 0), (width, base)), clamped=True)
    phases = [0.0, PI] * segments
    return rb.build(phases=phases, meta=dict(height=height, segments=segments, E=E))


def elephant2d(
    body_length: float = 0.26,
    body_height: float = 0.1,
    leg_length: float = 0.1,
    leg_width: float = 0.07,
    head_length: float = 0.06,
    trunk_length: float = 0.1,
    trunk_width: float = 0.05,
    E: float = 5e4,
    spacing: float = SPACING_2D,
) -> Robot:
    """An elephant: a body on two legs, a head in front (+x) and a trunk hanging from it.

    Groups 0-3: rear/front legs (left/right halves, as in `biped2d`); groups 4-7: the trunk's
    upper and lower segments, each with left/right muscles. The legs walk while the trunk
    swings; the trunk ends above the ground.
    """
    rb = RobotBuilder("elephant2d", 2, spacing, Material(E=E), frequency=4.0, amplitude=0.5)
    y_body = leg_length
    rb.add(Box((0, y_body), (body_length, y_body + body_height)))
    head_bottom = y_body + 0.3 * body_height
    rb.add(Box((body_length, head_bottom), (body_length + head_length, y_body + body_height)))
    _split_leg_2d(rb, 0.0, leg_width, leg_length, 0.0, (0, 1))
    _split_leg_2d(rb, body_length - leg_width, leg_width, leg_length, 0.0, (2, 3))
    x_t = body_length + head_length - trunk_width
    bottom = max(head_bottom - trunk_length, 0.3 * leg_length)
    mid = (head_bottom + bottom) / 2
    _split_leg_2d(rb, x_t, trunk_width, head_bottom - mid, mid, (4, 5))
    _split_leg_2d(rb, x_t, trunk_width, mid - bottom, bottom, (6, 7))
    phases = [PI / 2, 3 * PI / 2, 0.0, PI, 0.0, PI, PI / 2, 3 * PI / 2]
    return rb.build(phases=phases, meta=dict(body_length=body_length, trunk_length=trunk_length))


def gripper2d(
    palm_width: float = 0.3,
    palm_height: float = 0.04,
    finger_length: float = 0.2,
    finger_width: float = 0.05,
    E: float = 5e4,
    spacing: float = SPACING_2D,
) -> Robot:
    """A two-finger gripper: a clamped palm with two fingers hanging from its ends.

    Each finger has an inner and an outer vertical muscle: groups 0/1 = left finger outer/inner,
    2/3 = right finger inner/outer. Contracting the inner halves (phase 0 of the default
    actuation) curls both fingers towards the middle, closing the grip on an object placed
    between them (see `softsense.robots.objects`).
    """
    rb = RobotBuilder("gripper2d", 2, spacing, Material(E=E), frequency=1.0, amplitude=0.6)
    top = finger_length + palm_height
    rb.add(Box((0, finger_length), (palm_width, top)), clamped=True)
    _split_leg_2d(rb, 0.0, finger_width, finger_length, 0.0, (0, 1))
    _split_leg_2d(rb, palm_width - finger_width, finger_width, finger_length, 0.0, (2, 3))
    robot = rb.build(
        phases=[PI, 0.0, 0.0, PI], meta=dict(finger_length=finger_length, palm_width=palm_width)
    )
    return robot


def _leg_3d(rb: RobotBuilder, lo, size, groups: tuple[int, int]) -> None:
    """A 3D leg box split along x into back/front vertical muscles."""
    lo = np.asarray(lo, float)
    size = np.asarray(size, float)
    half = size[0] / 2
    rb.add(Box(lo, lo + [half, size[1], size[2]]), group=groups[0], fiber=(0, 1, 0))
    rb.add(Box(lo + [half, 0, 0], lo + size), group=groups[1], fiber=(0, 1, 0))


def arm3d(
    height: float = 0.35,
    width: float = 0.1,
    segments: int = 2,
    base: float = 0.03,
    E: float = 2e5,
    spacing: float = SPACING_3D,
) -> Robot:
    """A fixed-base 3D arm: a square column clamped at its base, each of ``segments`` segments
    with four vertical muscles (-x, +x, -z, +z sides; 4 * segments groups). The default
    actuation swings it around in a circle (phases 0, pi, pi/2, 3pi/2 per side). E = 200 kPa
    keeps it below its self-weight buckling length (0.51 m for the default 10 cm width)."""
    rb = RobotBuilder(
        "arm3d", 3, spacing, Material(E=E), frequency=1.5, amplitude=0.6, actuation_strength=6e4
    )
    seg = (height - base) / segments
    h = width / 2
    for k in range(segments):
        y0, y1 = base + k * seg, base + (k + 1) * seg
        rb.add(Box((0, y0, 0), (h, y1, width)), group=4 * k, fiber=(0, 1, 0))
        rb.add(Box((h, y0, 0), (width, y1, width)), group=4 * k + 1, fiber=(0, 1, 0))
        # The z halves overlap the x halves; they are the front/back quarter of each side.
        rb.add(Box((0, y0, 0), (width, y1, width / 4)), group=4 * k + 2, fiber=(0, 1, 0))
        rb.add(Box((0, y0, 3 * width / 4), (width, y1, width)), group=4 * k + 3, fiber=(0, 1, 0))
    rb.add(Box((0, 0, 0), (width, base, width)), clamped=True)
    phases = [0.0, PI, PI / 2, 3 * PI / 2] * segments
    return rb.build(phases=phases, meta=dict(height=height, segments=segments))


def _legged_3d(
    name: str,
    n_pairs: int,
    body_length: float,
    body_width: float,
    body_height: float,
    leg_length: float,
    leg_size: float,
    E: float,
    spacing: float,
    phases: list[float],
) -> Robot:
    rb = RobotBuilder(name, 3, spacing, Material(E=E), frequency=4.0, amplitude=0.5)
    rb.add(Box((0, leg_length, 0), (body_length, leg_length + body_height, body_width)))
    xs = np.linspace(0, body_length - leg_size, n_pairs)
    g = 0
    for x in xs:
        for z in (0.0, body_width - leg_size):
            _leg_3d(rb, (x, 0, z), (leg_size, leg_length, leg_size), (g, g + 1))
            g += 2
    return rb.build(phases=phases, meta=dict(body_length=body_length, legs=2 * n_pairs))


def quadruped3d(
    body_length: float = 0.3,
    body_width: float = 0.16,
    body_height: float = 0.08,
    leg_length: float = 0.1,
    leg_size: float = 0.07,
    E: float = 5e4,
    spacing: float = SPACING_3D,
) -> Robot:
    """A four-legged walker: a body on four legs, each leg two vertical muscles (back/front
    halves along x; 8 groups, legs ordered rear-left, rear-right, front-left, front-right). The
    default actuation is a trot: diagonal legs in phase, the two halves of a leg in antiphase,
    the front legs a quarter period behind the rear ones."""
    trot = []
    for leg_phase in (PI / 2, PI / 2 + PI, 0.0, PI):  # RL, RR, FL, FR
        trot += [leg_phase, leg_phase + PI]
    return _legged_3d(
        "quadruped3d",
        2,
        body_length,
        body_width,
        body_height,
        leg_length,
        leg_size,
        E,
        spacing,
        trot,
    )


def hexapod3d(
    body_length: float = 0.36,
    body_width: float = 0.16,
    body_height: float = 0.07,
    leg_length: float = 0.09,
    leg_size: float = 0.06,
    E: float = 5e4,
    spacing: float = SPACING_3D,
) -> Robot:
    """A six-legged walker: three pairs of legs, each leg two vertical muscles (12 groups,
    legs ordered rear to front, left then right). The default actuation is a tripod gait
    (rear-left, middle-right, front-left in phase; the other tripod in antiphase), with each
    pair a quarter period ahead of the pair in front of it."""
    phases = []
    for pair in range(3):
        for side in range(2):
            leg_phase = (PI / 2) * (2 - pair) + PI * ((pair + side) % 2)
            phases += [leg_phase, leg_phase + PI]
    return _legged_3d(
        "hexapod3d",
        3,
        body_length,
        body_width,
        body_height,
        leg_length,
        leg_size,
        E,
        spacing,
        phases,
    )


#: Every robot of the library by name, with whether it walks (legged) or swings (arm).
ROBOTS: dict[str, Callable[..., Robot]] = {
    "biped2d": biped2d,
    "arm2d": arm2d,
    "elephant2d": elephant2d,
    "gripper2d": gripper2d,
    "arm3d": arm3d,
    "quadruped3d": quadruped3d,
    "hexapod3d": hexapod3d,
}
LEGGED = ("biped2d", "elephant2d", "quadruped3d", "hexapod3d")
ARMS = ("arm2d", "arm3d")


def make_robot(name: str, **params) -> Robot:
    """Build a library robot by name; unknown names list the available ones."""
    try:
        factory = ROBOTS[name]
    except KeyError:
        raise ValueError(f"unknown robot {name!r}; available: {', '.join(ROBOTS)}") from None
    return factory(**params)
