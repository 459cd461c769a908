"""The numpy mirror of the encoder that infers z while acting: same numbers as torch, never stale, clear errors."""

from __future__ import annotations

import copy
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import torch as th
from torch import nn

import melts_envs  # noqa: F401  (registers the ids)
from sb3_melts import SACMelts
from sb3_melts.task_inference import TaskInferenceModel
from sb3_melts.task_inference.numpy_encoder import NumpyTaskEncoder


def _model(hidden: int = 19, seed: int = 0) -> TaskInferenceModel:
    th.manual_seed(seed)
    return TaskInferenceModel(obs_dim=3, action_dim=2, latent_dim=4, hidden_dim=hidden)


def _windows(model: TaskInferenceModel, batch: int, length: int = 6, seed: int = 1) -> tuple[th.Tensor, th.Tensor]:
    gen = th.Generator().manual_seed(seed)
    rows = th.randn(batch, length, model.row_dim, generator=gen)
    masks = (th.rand(batch, length, generator=gen) > 0.3).float()
    masks[0, :3] = 0.0  # an episode start: leading rows padded
    return rows, masks


def _assert_same(model: TaskInferenceModel, mirror: NumpyTaskEncoder, rows: th.Tensor, masks: th.Tensor) -> None:
    with th.no_grad():
        expected = model.encode(rows, masks)
    mu, log_var = mirror.encode(rows.numpy(), masks.numpy())
    np.testing.assert_allclose(mu, expected.mu.numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(log_var, expected.log_var.numpy(), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("batch", [1, 3, 8])
def test_mirror_matches_torch_encoder(batch: int) -> None:
    model = _model()
    mirror = NumpyTaskEncoder(model.context_encoder, model.task_encoder)
    _assert_same(model, mirror, *_windows(model, batch))


def test_mirror_sees_optimizer_steps_and_loaded_weights() -> None:
    model = _model()
    mirror = NumpyTaskEncoder(model.context_encoder, model.task_encoder)
    rows, masks = _windows(model, 2)
    before, _ = mirror.encode(rows.numpy(), masks.numpy())
    optimizer = th.optim.Adam(model.encoder_parameters(), lr=0.1)
    for _ in range(3):
        optimizer.zero_grad()
        model.encode(rows, masks).mu.sum().backward()
        optimizer.step()
    after, _ = mirror.encode(rows.numpy(), masks.numpy())
    assert np.abs(after - before).max() > 1e-3  # the weights moved, and the mirror saw it
    _assert_same(model, mirror, rows, masks)
    model.load_state_dict(_model(seed=5).state_dict())
    _assert_same(model, mirror, rows, masks)
    with th.no_grad():
        model.context_encoder.gru.weight_hh_l0.data.copy_(th.randn_like(model.context_encoder.gru.weight_hh_l0))
    _assert_same(model, mirror, rows, masks)
    # a parameter whose storage is replaced outright
    model.task_encoder.mu.weight.data = th.randn_like(model.task_encoder.mu.weight)
    _assert_same(model, mirror, rows, masks)


def test_mirror_rejects_what_it_cannot_mirror() -> None:
    model = _model()
    mirror = NumpyTaskEncoder(model.context_encoder, model.task_encoder)
    with pytest.raises(ValueError, match=r"windows must have shape \(B, T >= 1, 9\), got \(2, 5, 7\)"):
        mirror.encode(np.zeros((2, 5, 7), np.float32))
    with pytest.raises(ValueError, match=r"T >= 1"):
        mirror.encode(np.zeros((2, 0, 9), np.float32))
    with pytest.raises(ValueError, match=r"masks must have shape \(2, 5\)"):
        mirror.encode(np.zeros((2, 5, 9), np.float32), np.ones((2, 4), np.float32))
    model.double()
    with pytest.raises(TypeError, match="float32"):
        NumpyTaskEncoder(model.context_encoder, model.task_encoder).encode(np.zeros((1, 5, 9)))
    two_layers = _model()
    two_layers.context_encoder.gru = nn.GRU(9, 19, num_layers=2, batch_first=True)
    with pytest.raises(ValueError, match="one-layer unidirectional GRU"):
        NumpyTaskEncoder(two_layers.context_encoder, two_layers.task_encoder)
    assert NumpyTaskEncoder.supports(th.device("cpu")) and not NumpyTaskEncoder.supports(th.device("cuda"))


def _policy_and_obs(n: int = 4) -> tuple[SACMelts, th.Tensor]:
    model = SACMelts(
        "MlpPolicy",
        "MeltsPoint-v0",
        context_size=5,
        latent_dim=3,
        encoder_hidden_dim=12,
        learning_starts=0,
        policy_kwargs=dict(net_arch=[8]),
        seed=0,
        device="cpu",
    )
    env = model.get_env()
    obs = [env.reset()]
    for _ in range(n - 1):
        obs.append(env.step(np.array([env.action_space.sample()]))[0])
    return model, th.as_tensor(np.concatenate(obs), dtype=th.float32)


def test_acting_uses_the_mirror_with_the_same_latents_and_draws() -> None:
    model, obs = _policy_and_obs()
    policy = model.policy
    with th.no_grad():
        expected = policy.augment(obs, deterministic=True)
        got = policy.acting_input(obs, deterministic=True)
        np.testing.assert_allclose(got.numpy(), expected.numpy(), rtol=1e-5, atol=1e-6)
        assert policy._numpy_encoder is not None
        # a sampled z: the same torch draws on both paths
        th.manual_seed(3)
        expected = policy.augment(obs)
        th.manual_seed(3)
        got = policy.acting_input(obs)
    np.testing.assert_allclose(got.numpy(), expected.numpy(), rtol=1e-5, atol=1e-5)
    assert not np.allclose(got[:, -3:].numpy(), policy.acting_input(obs, deterministic=True)[:, -3:].detach().numpy())


def test_acting_falls_back_to_torch_for_large_batches_and_gradients() -> None:
    model, obs = _policy_and_obs()
    policy = model.policy
    policy.numpy_acting_max_batch = 2
    with th.no_grad():
        policy.acting_input(obs, deterministic=True)
    assert policy._numpy_encoder is None  # batch 4 > 2: torch
    policy.numpy_acting_max_batch = 8
    twin = copy.deepcopy(policy).double()  # float64 weights: torch, not the float32 mirror
    with th.no_grad():
        assert twin.acting_input(obs.double(), deterministic=True).dtype == th.float64
    assert twin._numpy_encoder is None
    out = policy.acting_input(obs, deterministic=True)  # gradients on: torch, and they reach the encoder
    out.sum().backward()
    assert policy.task_inference.context_encoder.gru.weight_hh_l0.grad is not None


def test_mirror_is_safe_to_share_between_threads() -> None:
    model = _model(hidden=32)
    mirror = NumpyTaskEncoder(model.context_encoder, model.task_encoder)
    inputs = [_windows(model, 1, length=16, seed=s) for s in range(8)]
    expected = [mirror.encode(r.numpy(), m.numpy())[0] for r, m in inputs]

    def run(k: int) -> bool:
        rows, masks = inputs[k % 8]
        return all(np.array_equal(mirror.encode(rows.numpy(), masks.numpy())[0], expected[k % 8]) for _ in range(200))

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads between almost every bytecode, so that a shared buffer would race
    try:
        with ThreadPoolExecutor(4) as pool:
            assert all(pool.map(run, range(16)))
    finally:
        sys.setswitchinterval(interval)


def test_a_deep_copied_policy_acts_with_its_own_weights() -> None:
    model, obs = _policy_and_obs()
    policy = model.policy
    with th.no_grad():
        policy.acting_input(obs, deterministic=True)  # the mirror exists before the copy
        twin = copy.deepcopy(policy)
        for p in twin.task_inference.task_encoder.parameters():
            p.add_(1.0)
        np.testing.assert_allclose(
            twin.acting_input(obs, deterministic=True).numpy(), twin.augment(obs, deterministic=True).numpy(), atol=1e-5
        )
        assert not np.allclose(twin.acting_input(obs, True).numpy(), policy.acting_input(obs, True).numpy())
