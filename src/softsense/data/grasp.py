"""Grasp (tactile) datasets: the gripper closes on an object; its sensors record T frames.

Paper Section V-A. ``gripper2d`` runs a fixed open-loop closing trajectory (the inner muscles
ramp to full contraction, the outer ones stay relaxed) with Gaussian actuator noise, on an
object whose position and size are randomised:

- ``grasp-shape``: four classes -- square, diamond, triangle, no object -- in equal numbers;
- ``grasp-stiffness``: a ball whose Young's modulus is log-uniform over [1e3, 1e6] Pa.

The paper draws E from 1 to 1e4 in its simulator's units. In SI units, with our gripper
(E = 5e4 Pa) and objects of 500 kg/m^3, a ball softer than about 10^2.6 Pa slumps under its own
weight (rho g h ~ 400 Pa) below the fingertips: the gripper barely touches it, and grasps of
softer balls record the same readings (measured, centred 8 cm ball: identical to 1e-4 for all
E <= 10^2.5 Pa; a 10 cm puddle still brushes the fingers). The range therefore sits where
the gripper can feel the ball: the readings still change with E at 1e6 Pa, 20x stiffer than
the gripper. It spans 3 decades, one fewer than the paper's 4, because stiffer balls need
smaller time steps (a 1e6 Pa ball costs about 6 times a 1e4 Pa one).

Each simulation is one item of the store: ``readings`` (T, N, 2d) of the N candidate sensors,
``label`` (class index, or log10 E), and the drawn object parameters. Items are independent
and each has its own seed, so the dataset is identical for any number of workers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import warp as wp

from ..robots import make_robot
from ..robots.objects import grasp_object
from ..sensing import channel_names, choose_candidates, sensor_readings
from ..sim import as_actuation, rollout
from .store import Field

SHAPE_CLASSES = ("square", "diamond", "triangle", "none")
#: Gripper geometry used for grasping: a narrower palm than the library default, so fingers of
#: 20 cm reach objects of 6-10 cm (measured: a 1.0 ramp squeezes an 8 cm square by 8 mm).
GRIPPER_PARAMS = {"palm_width": 0.24}


@dataclass(frozen=True)
class GraspProfile:
    """Sizes of a grasp dataset. ``per_class``: simulations per shape class; ``stiffness``:
    simulations of the ball; ``frames``: T recorded frames over ``duration_s`` seconds;
    ``candidates``: N candidate sensors; ``actuator_noise``: std of the per-step Gaussian
    actuation noise (fraction of full actuation); ``size_range`` (m) and ``offset_range`` (m):
    object size and horizontal offset, uniform; ``log10_E_range``: the ball's log10 Young's
    modulus (Pa), uniform; ``shape_E``: the shapes' Young's modulus (Pa)."""

    name: str
    per_class: int
    stiffness: int
    frames: int
    duration_s: float
    candidates: int = 400
    actuator_noise: float = 0.05
    size_range: tuple[float, float] = (0.06, 0.1)
    offset_range: float = 0.015
    log10_E_range: tuple[float, float] = (3.0, 6.0)
    shape_E: float = 5e3


PROFILES = {
    "smoke": GraspProfile(
        "smoke", per_class=2, stiffness=6, frames=8, duration_s=0.08, candidates=64
    ),
    "quick": GraspProfile("quick", per_class=30, stiffness=150, frames=50, duration_s=0.5),
    "paper": GraspProfile("paper", per_class=120, stiffness=1000, frames=50, duration_s=0.5),
}


#: Profile fields that do not affect a dataset of each kind. They are left out of its stored
#: settings, so that changing, e.g., the stiffness range does not invalidate shape datasets.
_UNUSED_BY_KIND = {
    "grasp-shape": ("stiffness", "log10_E_range"),
    "grasp-stiffness": ("per_class", "shape_E"),
}


def profile_settings(kind: str, profile: GraspProfile) -> dict:
    """The fields of ``profile`` that determine a ``kind`` dataset (stored in its settings)."""
    return {k: v for k, v in asdict(profile).items() if k not in _UNUSED_BY_KIND[kind]}


def item_count(kind: str, profile: GraspProfile) -> int:
    return profile.per_class * len(SHAPE_CLASSES) if kind == "grasp-shape" else profile.stiffness


def item_params(kind: str, profile: GraspProfile, seed: int, index: int) -> dict:
    """The randomised parameters of item ``index``, from its own seed ``(seed, index)``."""
    rng = np.random.default_rng([seed, index])
    size = float(rng.uniform(*profile.size_range))
    offset = float(rng.uniform(-profile.offset_range, profile.offset_range))
    noise_seed = int(rng.integers(2**31))
    if kind == "grasp-shape":
        label = index % len(SHAPE_CLASSES)
        return {
            "shape": SHAPE_CLASSES[label],
            "label": float(label),
            "size": size,
            "offset": offset,
            "E": profile.shape_E,
            "noise_seed": noise_seed,
        }
    log_e = float(rng.uniform(*profile.log10_E_range))
    return {
        "shape": "ball",
        "label": log_e,
        "size": size,
        "offset": offset,
        "E": 10.0**log_e,
        "noise_seed": noise_seed,
    }


def fields(profile: GraspProfile) -> dict[str, Field]:
    return {
        "readings": Field((profile.frames, profile.candidates, 4), "float32"),
        "label": Field((), "float32"),
        "object_size": Field((), "float32"),
        "object_offset": Field((), "float32"),
        "object_E": Field((), "float32"),
    }


def closing_actuation(
    steps: int, dt: float, duration: float, noise: float, seed: int
) -> np.ndarray:
    """(steps, 4) actuation: inner muscles (groups 1, 2) ramp 0 -> 1 over the first 60% of
    the grasp and hold; outer muscles (0, 3) relaxed; plus N(0, noise) on every entry."""
    t = np.arange(steps) * dt
    ramp = np.minimum(1.0, t / (0.6 * duration))
    act = np.zeros((steps, 4))
    act[:, 1] = ramp
    act[:, 2] = ramp
    return act + np.random.default_rng(seed).normal(0.0, noise, size=act.shape)


def simulate_item(
    kind: str, profile: GraspProfile, params: dict, device: str | None = None
) -> dict[str, np.ndarray]:
    """Run one grasp and return its fields."""
    robot = make_robot("gripper2d", **GRIPPER_PARAMS)
    candidates = choose_candidates(
        robot.num_particles, profile.candidates, seed=0, exclude=robot.clamped_indices
    )
    builder = robot.to_builder()
    if params["shape"] != "none":
        obj = grasp_object(
            params["shape"],
            size=params["size"],
            center=(0.5 + params["offset"], 0.5),
            E=params["E"],
        )
        # Rest it on the ground (the diamond's corner is lower than size / 2).
        lift = builder.ground_height + obj.spacing / 2 - obj.x[:, 1].min()
        obj.translated((0.0, lift)).add_to(builder, actuated=False)
    model, state = builder.finalize(device=device)
    steps = int(round(profile.duration_s / model.dt))
    every = max(1, steps // profile.frames)
    steps = every * profile.frames
    act = closing_actuation(
        steps, model.dt, profile.duration_s, profile.actuator_noise, params["noise_seed"]
    )
    idx = wp.array(candidates.astype(np.int32), dtype=wp.int32, device=model.device)
    frames: list[np.ndarray] = []

    def record(s):
        if s.step % every == 0:
            frames.append(sensor_readings(s, idx).numpy().copy())

    rollout(model, state, as_actuation(model, act), callback=record)
    return {
        "readings": np.stack(frames).astype(np.float32),
        "label": np.float32(params["label"]),
        "object_size": np.float32(params["size"] if params["shape"] != "none" else 0.0),
        "object_offset": np.float32(params["offset"] if params["shape"] != "none" else 0.0),
        "object_E": np.float32(params["E"] if params["shape"] != "none" else 0.0),
    }


def dataset_meta(profile: GraspProfile) -> dict:
    """Store metadata: robot, candidate set and rest positions, channel layout, classes."""
    robot = make_robot("gripper2d", **GRIPPER_PARAMS)
    candidates = choose_candidates(
        robot.num_particles, profile.candidates, seed=0, exclude=robot.clamped_indices
    )
    return {
        "robot": {"name": "gripper2d", "params": GRIPPER_PARAMS},
        "candidates": candidates.tolist(),
        "candidate_rest_positions": robot.x[candidates].round(6).tolist(),
        "channels": channel_names(2),
        "classes": list(SHAPE_CLASSES),
        "profile": asdict(profile),
    }
