"""Explicit randomness: library code draws from generators it is given or owns, never seeds or
reads torch's global generator, and a seed reproduces a result whatever ran before it."""

from __future__ import annotations

import ast
import io
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from softsense.models import ProprioceptionVAE, drawing_from, proprioception_loss, seeded
from softsense.placement import CoLearner, CoLearningConfig, share_generator

SRC = Path(__file__).resolve().parents[1] / "src" / "softsense"

#: Calls that set (or reseed) a global random state.
GLOBAL_SEEDING = {
    "torch.manual_seed",
    "torch.seed",
    "torch.set_rng_state",
    "torch.random.manual_seed",
    "torch.random.seed",
    "torch.random.set_rng_state",
    "torch.cuda.manual_seed",
    "torch.cuda.manual_seed_all",
    "torch.cuda.set_rng_state",
    "numpy.random.seed",
    "numpy.random.set_state",
    "random.seed",
}
#: (module under src/softsense, call) pairs allowed, with the reason.
ALLOWED = {
    ("models/seeding.py", "torch.set_rng_state"): (
        "drawing_from sets the global CPU state only inside torch.random.fork_rng, which "
        "restores it on exit: nn initialisers take no generator, so this is how they draw "
        "from an explicit one"
    ),
}
#: torch functions that draw random numbers: library code must pass them ``generator=``.
TORCH_DRAWS = {
    "rand", "randn", "randint", "randperm", "normal", "bernoulli", "multinomial", "poisson",
    "rand_like", "randn_like", "randint_like",
}  # fmt: skip
#: NumPy's legacy global-state functions (a `numpy.random.Generator` is the explicit way).
NUMPY_GLOBAL = {
    "rand", "randn", "randint", "random", "random_sample", "choice", "permutation", "shuffle",
    "normal", "uniform", "integers", "binomial", "poisson",
}  # fmt: skip


def _aliases(tree: ast.Module) -> dict[str, str]:
    """Local name -> dotted name it was imported as (``import numpy as np``: np -> numpy)."""
    names = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                names[a.asname or a.name.split(".")[0]] = (
                    a.name if a.asname else a.name.split(".")[0]
                )
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            for a in node.names:
                names[a.asname or a.name] = f"{node.module}.{a.name}"
    return names


def _dotted(func: ast.expr, aliases: dict[str, str]) -> str | None:
    """``torch.cuda.manual_seed`` for a call of that plain dotted name (aliases resolved);
    None when the callee is not a chain of names (e.g. ``torch.Generator().manual_seed``)."""
    parts = []
    while isinstance(func, ast.Attribute):
        parts.append(func.attr)
        func = func.value
    if not isinstance(func, ast.Name):
        return None
    parts.append(aliases.get(func.id, func.id))
    return ".".join(reversed(parts))


def _calls() -> list[tuple[str, int, str, ast.Call]]:
    """(module path relative to src/softsense, line, dotted callee, call) of every call."""
    found = []
    for path in sorted(SRC.rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        aliases = _aliases(tree)
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and (name := _dotted(node.func, aliases)):
                found.append((path.relative_to(SRC).as_posix(), node.lineno, name, node))
    return found


def test_the_scan_resolves_aliases_and_skips_explicit_generators():
    tree = ast.parse(
        "import numpy as np\nfrom torch import manual_seed as ms\nimport torch\n"
        "np.random.seed(0)\nms(1)\ntorch.Generator().manual_seed(2)\n"
    )
    aliases = _aliases(tree)
    names = [_dotted(n.func, aliases) for n in ast.walk(tree) if isinstance(n, ast.Call)]
    assert "numpy.random.seed" in names and "torch.manual_seed" in names
    assert "torch.Generator.manual_seed" not in names  # a generator's own seeding is explicit


def test_library_code_seeds_no_global_generator():
    offenders = [
        f"{module}:{line} {name}"
        for module, line, name, _ in _calls()
        if name in GLOBAL_SEEDING and (module, name) not in ALLOWED
    ]
    assert offenders == []
    # The allow-list names only calls that exist (no stale entries).
    present = {(m, n) for m, _, n, _ in _calls()}
    assert set(ALLOWED) <= present


def test_random_draws_in_library_code_name_their_generator():
    offenders = []
    for module, line, name, call in _calls():
        head, _, fn = name.rpartition(".")
        if head == "torch" and fn in TORCH_DRAWS:
            if not any(k.arg == "generator" for k in call.keywords):
                offenders.append(f"{module}:{line} {name} without generator=")
        elif head == "numpy.random" and fn in NUMPY_GLOBAL:
            offenders.append(f"{module}:{line} {name} (use numpy.random.default_rng)")
    assert offenders == []


# -- drawing_from --------------------------------------------------------------------------


def test_drawing_from_builds_the_weights_of_a_global_seed_and_leaves_the_global_state():
    with torch.random.fork_rng(devices=[]):  # what the old code did, kept inside a fork
        torch.manual_seed(3)
        reference = ProprioceptionVAE(12, 5, 2, latent=4)
        after = torch.rand(4)
    torch.rand(7)  # any global state
    before = torch.get_rng_state()
    gen = seeded(3)
    with drawing_from(gen) as inside:
        assert inside is gen
        built = ProprioceptionVAE(12, 5, 2, latent=4)
    assert torch.equal(torch.get_rng_state(), before)
    for name, value in reference.state_dict().items():
        assert torch.equal(built.state_dict()[name], value), name
    assert torch.equal(torch.rand(4, generator=gen), after)  # the generator went on from there


def test_drawing_from_hands_the_draws_back_even_when_the_build_fails():
    gen = seeded(0)
    before = torch.get_rng_state()
    with pytest.raises(RuntimeError, match="boom"), drawing_from(gen):
        torch.rand(5)
        raise RuntimeError("boom")
    assert torch.equal(torch.get_rng_state(), before)
    assert torch.equal(gen.get_state(), _advanced(seeded(0), 5).get_state())


def _advanced(gen: torch.Generator, n: int) -> torch.Generator:
    torch.rand(n, generator=gen)
    return gen


# -- CoLearner -------------------------------------------------------------------------------


def _vae_problem(seed: int = 0):
    """A tiny proprioception problem: 10 candidates, 6 targets, 2D, and its learner."""
    data = np.random.default_rng(seed)
    points = torch.from_numpy(data.normal(size=(24, 10, 6)).astype(np.float32))
    targets = torch.from_numpy(data.normal(size=(24, 6, 4)).astype(np.float32))
    with drawing_from(seeded(seed)):
        model = ProprioceptionVAE(10, 6, 2, latent=3, encoder_hidden=(8,), features=8)
    cfg = CoLearningConfig(
        budget=3, lr=1e-2, warmup_epochs=1, max_sparsify_epochs=2, finetune_epochs=1, seed=seed
    )
    learner = CoLearner(model, lambda m, b: proprioception_loss(m, *b)[0], cfg)
    return learner, points, targets


def _epoch(learner: CoLearner, points, targets) -> float:
    perm = torch.randperm(len(points), generator=learner.generator)
    return learner.epoch([(points[perm[i : i + 8]], targets[perm[i : i + 8]]) for i in (0, 8, 16)])


def test_a_colearner_leaves_the_global_generator_untouched():
    torch.rand(3)
    before = torch.get_rng_state()
    learner, points, targets = _vae_problem()
    start = learner.generator.get_state()
    while not learner.done:
        _epoch(learner, points, targets)
    learner.load_state_dict(learner.state_dict())
    assert torch.equal(torch.get_rng_state(), before)
    assert not torch.equal(learner.generator.get_state(), start)  # it did draw: from its own
    # Both sampling layers draw from the learner's generator.
    model = learner.model
    assert model.select.generator is learner.generator and model.generator is learner.generator


def test_share_generator_reaches_every_sampling_layer_and_nothing_else():
    model = ProprioceptionVAE(10, 6, 2)
    gen = seeded(1)
    assert share_generator(model, gen) == 2  # the VAE and its selection layer
    assert model.generator is gen and model.psfe.select.generator is gen
    assert not hasattr(model.decoder, "generator")
    model.train()
    a = model.select()
    model.select.generator = seeded(1)
    assert torch.equal(model.select(), a)  # the samples are the generator's


def test_an_explicit_generator_argument_wins_and_eval_mode_draws_nothing():
    from softsense.models import SparseSensorSelection, TactileLSTM

    sel = SparseSensorSelection(30, "paper", init_logit=0.0).train()
    sel.generator = seeded(1)
    a = sel(generator=seeded(2))
    assert torch.equal(sel.generator.get_state(), seeded(1).get_state())  # not drawn from
    assert torch.equal(a, sel(generator=seeded(2)))
    # Evaluation (what scoring and every split's error do) draws from nothing.
    gen = seeded(3)
    vae, lstm = ProprioceptionVAE(10, 6, 2), TactileLSTM(10, 2, outputs=4)
    before = torch.get_rng_state()
    for model in (vae, lstm):
        share_generator(model, gen)
        model.eval()
    state = gen.get_state()
    with torch.no_grad():
        vae(torch.randn(4, 10, 6, generator=seeded(4)))
        lstm(torch.randn(2, 3, 10, 6, generator=seeded(4)))
    assert torch.equal(gen.get_state(), state)
    vae.train()
    vae(torch.randn(4, 10, 6, generator=seeded(4)))  # training mode does draw, from gen
    assert not torch.equal(gen.get_state(), state)
    assert torch.equal(torch.get_rng_state(), before)


def test_a_colearner_seed_reproduces_its_training_whatever_ran_before():
    runs = []
    for disturb in (0, 1):
        torch.rand(5 + disturb)  # a different global state before each
        torch.manual_seed(100 + disturb)
        learner, points, targets = _vae_problem()
        losses = []
        while not learner.done:
            losses.append(_epoch(learner, points, targets))
        runs.append((losses, learner.result()))
    (loss_a, a), (loss_b, b) = runs
    assert loss_a == loss_b
    np.testing.assert_array_equal(a.theta, b.theta)
    assert a.placement.indices == b.placement.indices


def test_a_checkpointed_generator_loads_weights_only_and_resumes_the_stream():
    learner, points, targets = _vae_problem(2)
    _epoch(learner, points, targets)
    rng = learner.state_dict()["rng"]
    # The same kind of state torch.get_rng_state() gives: checkpoints written when the
    # learner saved the global state load unchanged.
    assert rng.dtype == torch.uint8 and rng.shape == torch.get_rng_state().shape
    buf = io.BytesIO()
    torch.save({"rng": rng}, buf)
    buf.seek(0)
    loaded = torch.load(buf, weights_only=True)["rng"]
    expected = torch.rand(6, generator=learner.generator)
    other, _, _ = _vae_problem(5)
    other.generator.set_state(loaded)
    assert torch.equal(torch.rand(6, generator=other.generator), expected)


# -- training runs -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def motion_store(tmp_path_factory):
    from softsense.data import generate

    path = tmp_path_factory.mktemp("data") / "biped2d-motion-smoke.zarr"
    generate("motion", str(path), profile="smoke", robot="biped2d", workers=1, progress=False)
    return str(path)


def _run_cfg(data: str, **kw):
    from softsense.experiments import RunConfig

    base = dict(
        robot="biped2d", method="learned", budget=3, seed=0, data=data, epochs=2,
        warmup_epochs=1, max_sparsify_epochs=2, batch_size=4, logit_lr=0.05, noise=0.02,
    )  # fmt: skip
    base.update(kw)
    return RunConfig(**base)


def test_a_training_run_leaves_the_global_generator_untouched(motion_store, tmp_path):
    from softsense.experiments.train import train_run

    torch.rand(2)
    before = torch.get_rng_state()
    metrics = train_run(_run_cfg(motion_store), tmp_path / "run")
    assert torch.equal(torch.get_rng_state(), before)
    assert np.isfinite(metrics["test_error_at_best_val"])


def test_a_run_seed_reproduces_the_run_whatever_ran_before(motion_store, tmp_path):
    from softsense.experiments.train import train_run

    cfg = _run_cfg(motion_store, method="random")
    torch.manual_seed(1)
    a = train_run(cfg, tmp_path / "a")
    torch.rand(11)  # the global stream moves on between the runs
    b = train_run(cfg, tmp_path / "b")
    a.pop("wall_s"), b.pop("wall_s")
    assert a == b
    curves = [json.loads((tmp_path / r / "curves.json").read_text()) for r in "ab"]
    assert curves[0] == curves[1]


# -- closed-loop control ------------------------------------------------------------------


def _control_scene():
    from softsense.models import DeployedObserver
    from softsense.robots import crawler2d

    model, state = crawler2d(res=32).finalize(precision="float64")
    sensors = np.array([3, 40, 90, 150])
    with drawing_from(seeded(0)):
        vae = ProprioceptionVAE(num_candidates=4, num_targets=5, dim=2)
    vae.select.fix(torch.ones(4))
    one = np.ones(4)
    obs = DeployedObserver(
        vae, list(range(4)), 0 * one, 0.01 * one, 0 * one, one,
        np.linspace(-1, 1, 8).reshape(4, 2), outputs=("latent",),
    ).double()  # fmt: skip
    for p in obs.parameters():
        p.requires_grad_(False)
    t = np.arange(40)[:, None] * model.dt
    gait = 0.6 * np.sin(2 * np.pi * 4.0 * t + np.arange(model.num_groups)[None, :])
    return model, state, sensors, obs, gait


def test_closed_loop_fits_leave_the_global_generator_untouched_and_follow_their_seed():
    from softsense.control import imitate, optimise_closed_loop

    model, state, sensors, obs, gait = _control_scene()
    results = []
    for disturb in (3, 4):
        torch.rand(disturb)
        before = torch.get_rng_state()
        ctrl, rms = imitate(
            model, state, obs, sensors, gait, interval=20, epochs=5, seed=7, input_noise=0.5
        )
        res = optimise_closed_loop(
            model, state, obs, sensors, steps=40, interval=20, iterations=1, seed=7
        )
        assert torch.equal(torch.get_rng_state(), before)
        results.append((ctrl.state_dict(), rms, res.distance))
    (ctrl_a, rms_a, dist_a), (ctrl_b, rms_b, dist_b) = results
    assert rms_a == rms_b and dist_a == dist_b
    for name, value in ctrl_a.items():
        assert torch.equal(ctrl_b[name], value), name
