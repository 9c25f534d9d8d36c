"""The actor weights shipped with the package and the embedded default datasets."""

from __future__ import annotations

from pathlib import Path

import minari
import numpy as np
import pytest
import torch

from sb3_adr.datasets.embedded import (
    EMBEDDED_ACTORS,
    WEIGHTS_DIR,
    SquashedGaussianActor,
    embedded_actor_note,
    load_embedded_actor,
    make_embedded_datasets,
)
from sb3_adr.machine import describe_machine

SHARED_HOPPER = Path("/work/shared/behavior_policies/Hopper-v5")
WALKER_ACTOR = Path(__file__).resolve().parents[1] / "benchmarks" / "behavior" / "Walker2d-v5-v1" / "actor_240000.pt"
SOURCES = {"expert": "sac_520000.zip", "medium": "sac_220000.zip"}


def _observations(n: int = 64) -> np.ndarray:
    return np.random.default_rng(0).normal(scale=1.0, size=(n, 11)).astype(np.float32)


@pytest.mark.parametrize("kind", sorted(EMBEDDED_ACTORS))
def test_shipped_weights_are_small_plain_tensors(kind):
    path = WEIGHTS_DIR / EMBEDDED_ACTORS[kind]
    assert path.stat().st_size < 1_000_000
    payload = torch.load(path, weights_only=True)
    assert all(isinstance(value, torch.Tensor) for value in payload["state_dict"].values())
    note = embedded_actor_note(kind)
    assert note["source"] == SOURCES[kind] and note["command"].startswith("sb3-adr behavior export-actor")
    assert note["recorded"]["mean_return"] > 0


@pytest.mark.parametrize("kind", sorted(EMBEDDED_ACTORS))
def test_rebuilt_actor_matches_sb3_deterministic_actions(kind):
    zip_path = SHARED_HOPPER / SOURCES[kind]
    if not zip_path.exists():
        pytest.skip(f"{zip_path} is not available")
    from stable_baselines3 import SAC

    model = SAC.load(zip_path, device="cpu")
    obs = _observations()
    expected, _ = model.predict(obs, deterministic=True)
    actor = load_embedded_actor(kind)
    with torch.no_grad():
        actual = actor(torch.as_tensor(obs), deterministic=True).numpy()
    np.testing.assert_allclose(actual, expected, atol=1e-5)
    policy = actor.as_policy(deterministic=True)
    np.testing.assert_allclose(np.stack([policy(o) for o in obs]), expected, atol=1e-5)
    np.testing.assert_allclose(
        SquashedGaussianActor.from_sb3(model)(torch.as_tensor(obs)).detach(), expected, atol=1e-6
    )


def test_stochastic_actions_match_sb3_distribution():
    zip_path = SHARED_HOPPER / SOURCES["medium"]
    if not zip_path.exists():
        pytest.skip(f"{zip_path} is not available")
    from stable_baselines3 import SAC

    model = SAC.load(zip_path, device="cpu")
    obs = np.repeat(_observations(1), 4000, axis=0)
    torch.manual_seed(0)
    sb3_actions, _ = model.predict(obs, deterministic=False)
    policy = load_embedded_actor("medium").as_policy(deterministic=False, seed=0)
    ours = np.stack([policy(o) for o in obs[:4000]])
    assert np.all(np.abs(ours) <= 1.0)
    np.testing.assert_allclose(ours.mean(axis=0), sb3_actions.mean(axis=0), atol=0.03)
    np.testing.assert_allclose(ours.std(axis=0), sb3_actions.std(axis=0), atol=0.03)


def test_numpy_policy_equals_torch_forward():
    actor = load_embedded_actor("expert")
    obs = _observations(8)
    policy = actor.as_policy(deterministic=True)
    with torch.no_grad():
        np.testing.assert_allclose(np.stack([policy(o) for o in obs]), actor(torch.as_tensor(obs)).numpy(), atol=1e-5)


def test_unknown_embedded_actor_is_named():
    with pytest.raises(ValueError, match="'huge'"):
        load_embedded_actor("huge")


def test_make_embedded_datasets_tiny(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    ids = make_embedded_datasets(size=2500, ref_episodes=1)
    assert ids == {kind: f"embedded/hopper/{kind}-v0" for kind in ("random", "medium", "expert", "medium-expert")}
    expert = minari.load_dataset(ids["expert"])
    medium = minari.load_dataset(ids["medium"])
    merged = minari.load_dataset(ids["medium-expert"])
    assert 0 < expert.total_steps <= 2500 and merged.total_steps == expert.total_steps + medium.total_steps
    metadata = expert.storage.metadata
    assert metadata["ref_max_score"] > metadata["ref_min_score"]
    assert metadata["num_episodes_average_score"] == 1
    assert "over only 1 episodes" in metadata["description"]
    assert f"Made on {describe_machine()}." in metadata["description"]
    # A second call keeps what exists (cheap), force=True remakes.
    assert make_embedded_datasets(size=2500, ref_episodes=1) == ids
    assert minari.load_dataset(ids["expert"]).total_steps == expert.total_steps


def test_too_small_a_size_is_named(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    with pytest.raises(ValueError, match="--size"):
        make_embedded_datasets(size=50, ref_episodes=1, kinds=("expert",))


def test_the_portable_forward_pass_computes_the_same_actions():
    """``as_policy(portable=True)`` is the same function (float64 instead of float32, the same noise draw)."""
    actor = SquashedGaussianActor.from_file(WALKER_ACTOR)
    obs = np.random.default_rng(0).standard_normal((50, 17))
    with torch.no_grad():
        expected = actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()
    portable = actor.as_policy(deterministic=True, portable=True)
    assert np.allclose([portable(o) for o in obs], expected, atol=1e-5)
    default, portable = actor.as_policy(False, seed=3), actor.as_policy(False, seed=3, portable=True)
    pairs = [(default(o), portable(o)) for o in obs]
    assert all(b.dtype == np.float32 and np.allclose(a, b, atol=1e-5) for a, b in pairs)
    assert not np.allclose(portable(obs[0]), portable(obs[0]))  # the noise moves on from call to call


@pytest.mark.parametrize("columns", [1, 2, 6, 256])
def test_the_portable_matrix_vector_product_adds_the_rows_in_order(columns):
    """Bit for bit ``((x0 w0 + x1 w1) + x2 w2) + ...``: an order no SIMD width changes (with one column numpy
    would switch to its pairwise sum, which groups the terms otherwise)."""
    from sb3_adr.datasets.embedded import _ordered_matvec

    rng = np.random.default_rng(columns)
    x, weight = rng.standard_normal(1000), rng.standard_normal((1000, columns))
    expected = x[0] * weight[0]
    for i in range(1, len(x)):
        expected = expected + x[i] * weight[i]
    assert _ordered_matvec(x, weight).tobytes() == expected.tobytes()


_KERNEL_PROBE = """
import hashlib, sys
import numpy as np
from sb3_adr.datasets.embedded import SquashedGaussianActor
actor = SquashedGaussianActor.from_file(sys.argv[1])
obs = np.random.default_rng(0).standard_normal((300, 17)) * 3
for portable in (False, True):
    policy = actor.as_policy(False, seed=1, portable=portable)
    print(hashlib.sha256(np.stack([policy(o) for o in obs]).tobytes()).hexdigest()[:16])
"""


def test_the_portable_actions_do_not_depend_on_the_kernels_numpy_and_the_blas_chose():
    """The same actions, bit for bit, with numpy's widest SIMD loops turned off and with OpenBLAS's oldest x86
    kernels: what another CPU would choose, on this one (docs/datasets.md, "Remaking on another machine")."""
    import os
    import subprocess
    import sys

    from sb3_adr.machine import cpu_kernels

    try:
        from numpy._core import _multiarray_umath as umath
    except ImportError:  # numpy 1.x
        from numpy.core import _multiarray_umath as umath
    above_baseline = [name for name in umath.__cpu_dispatch__ if umath.__cpu_features__.get(name)]
    variants = [{}, {"OPENBLAS_CORETYPE": "Prescott"}]
    if above_baseline:  # every dispatch target this CPU runs, off: numpy's baseline loops only
        variants.append({"NPY_DISABLE_CPU_FEATURES": " ".join(above_baseline)})
    hashes = []
    for variant in variants:
        env = {**os.environ, **variant}
        done = subprocess.run(
            [sys.executable, "-c", _KERNEL_PROBE, str(WALKER_ACTOR)], env=env, capture_output=True, text=True
        )
        assert done.returncode == 0, done.stderr
        hashes.append(done.stdout.split())
    default, portable = zip(*hashes)
    assert len(set(portable)) == 1, dict(zip(map(str, variants), portable))
    if len(set(default)) == 1:  # nothing to show: these settings do not change numpy's or the BLAS's results here
        pytest.skip(f"the kernel settings {variants} change no default action on this CPU ({cpu_kernels()})")
