"""ContextObservation and VecContextObservation: the same windows from a gymnasium wrapper and from a VecEnv wrapper.

VecContextObservation keeps each env's window from ``step_async`` / ``step_wait`` and ``terminal_observation``, so a
SubprocVecEnv of plain envs gets exactly the vectors ContextObservation builds inside each env (resets, terminations,
truncations, seeding), and SACMelts trains on it bit for bit as on a DummyVecEnv.
"""

import copy
import multiprocessing
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnvWrapper, VecNormalize

import melts_envs  # noqa: F401  (registers the ids)
from sb3_melts import SACMelts
from sb3_melts.common.wrappers import ContextLayout, ContextObservation, VecContextObservation, add_vec_context

from melts_tiny import TINY

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*Box .*infinity"),
    pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version"),
]

# SB3's default start method (forkserver) takes ~10 s per SubprocVecEnv here; the wrapper does not depend on it
SUBPROC = dict(start_method="fork") if "fork" in multiprocessing.get_all_start_methods() else {}


def subproc_vec_env(env_id, n_envs, seed, **kwargs):
    return make_vec_env(env_id, n_envs=n_envs, seed=seed, vec_env_cls=SubprocVecEnv, vec_env_kwargs=SUBPROC, **kwargs)


def reference_and_vec(env_id, n_envs, context_size, seed, subproc=False, env_kwargs=None):
    """ContextObservation inside each env, and VecContextObservation around the same plain envs."""
    kwargs = dict(n_envs=n_envs, seed=seed, env_kwargs=env_kwargs)
    inside = dict(wrapper_class=ContextObservation, wrapper_kwargs=dict(context_size=context_size))
    reference = make_vec_env(env_id, **inside, **kwargs)
    plain = subproc_vec_env(env_id, **kwargs) if subproc else make_vec_env(env_id, vec_env_cls=DummyVecEnv, **kwargs)
    return reference, VecContextObservation(plain, context_size)


def assert_same_steps(reference, venv, n_steps, action_scale=1.0, seed=0):
    """Step both with the same random actions (also outside the bounds); every return value must be equal."""
    np.testing.assert_array_equal(venv.reset(), reference.reset())
    assert list(venv.reset_infos) == list(reference.reset_infos)  # forwarded (an SB3 VecEnvWrapper keeps an empty list)
    rng = np.random.default_rng(seed)
    shape = (venv.num_envs, *venv.action_space.shape)
    n_terminated = n_truncated = 0
    for _ in range(n_steps):
        actions = (action_scale * rng.uniform(-1.2, 1.2, size=shape)).astype(np.float32)
        expected = reference.step(actions)
        got = venv.step(actions)
        np.testing.assert_array_equal(got[0], expected[0])
        # rewards pass through as the inner VecEnv gives them (SubprocVecEnv: float64, DummyVecEnv: float32)
        np.testing.assert_array_equal(got[1].astype(np.float32), expected[1])
        np.testing.assert_array_equal(got[2], expected[2])
        for e_info, g_info in zip(expected[3], got[3], strict=True):
            assert e_info.keys() == g_info.keys()
            if "terminal_observation" in e_info:
                assert g_info["terminal_observation"].dtype == np.float32
                np.testing.assert_array_equal(g_info["terminal_observation"], e_info["terminal_observation"])
                n_truncated += bool(e_info.get("TimeLimit.truncated"))
                n_terminated += not e_info.get("TimeLimit.truncated")
    return n_terminated, n_truncated


@pytest.mark.parametrize(
    ("env_id", "env_kwargs", "n_steps", "action_scale"),
    [
        ("MeltsPoint-v0", None, 130, 1.0),  # truncations only (50-step episodes)
        ("MeltsHopperVel-v0", dict(max_episode_steps=20), 150, 1.0),  # falls (terminations) and truncations
        ("Pendulum-v1", None, 420, 2.0),  # action bounds [-2, 2]: the window holds the actions scaled to [-1, 1]
    ],
)
def test_vec_windows_equal_context_observation_inside_each_env(env_id, env_kwargs, n_steps, action_scale):
    reference, venv = reference_and_vec(env_id, n_envs=3, context_size=5, seed=4, env_kwargs=env_kwargs)
    assert venv.observation_space == reference.observation_space
    n_terminated, n_truncated = assert_same_steps(reference, venv, n_steps, action_scale)
    assert n_truncated > 0
    if env_id == "MeltsHopperVel-v0":
        assert n_terminated > 0
    # seed() and set_options() reach the sub-envs: the next reset is reproduced too
    task = reference.env_method("tasks", "test", indices=[0])[0][0] if env_id.startswith("Melts") else None
    for vec in (reference, venv):
        vec.seed(11)
        if task is not None:
            vec.set_options([{"task": task}, {}, {}])
    assert_same_steps(reference, venv, 60, action_scale, seed=1)


def test_vec_windows_over_a_subproc_vec_env():
    reference, venv = reference_and_vec("melts_envs:MeltsHopperVel-v0", n_envs=2, context_size=3, seed=2, subproc=True)
    try:
        n_terminated, _ = assert_same_steps(reference, venv, 120)
        assert n_terminated > 0
    finally:
        venv.close()


def test_window_layout_of_a_terminal_observation_and_of_the_reset_after_it():
    venv = VecContextObservation(make_vec_env("MeltsPoint-v0", n_envs=1, seed=0), 2)
    layout = ContextLayout(4, 2, 2)
    obs = venv.reset()
    for t in range(50):
        previous = obs
        action = np.full((1, 2), 0.5, np.float32)
        obs, rewards, dones, infos = venv.step(action)
        assert dones[0] == (t == 49)
    terminal = infos[0]["terminal_observation"]
    last_row = terminal[layout.window_slice].reshape(2, -1)[-1]
    np.testing.assert_array_equal(last_row[:4], previous[0, :4])  # s of the last transition
    np.testing.assert_array_equal(last_row[4:6], action[0])  # a (bounds [-1, 1]: unscaled)
    assert last_row[6] == np.float32(rewards[0])  # r
    np.testing.assert_array_equal(last_row[7:], terminal[:4])  # s' = the terminal state
    np.testing.assert_array_equal(terminal[layout.mask_slice], [1, 1])
    assert not obs[0, layout.window_slice].any() and not obs[0, layout.mask_slice].any()  # the new episode's empty window


class Recorder(VecEnvWrapper):
    """Keeps every observation SB3 acts on, with the terminal observations, to compare with the replay buffer."""

    def reset(self):
        obs = self.venv.reset()
        self.seen = [obs.copy()]
        self.terminal = []
        return obs

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        self.seen.append(obs.copy())
        self.terminal.append({i: info["terminal_observation"].copy() for i, info in enumerate(infos) if dones[i]})
        return obs, rewards, dones, infos


def test_sacmelts_on_a_subproc_vec_env_trains_as_on_a_dummy_vec_env(tmp_path):
    subproc = subproc_vec_env("melts_envs:MeltsPoint-v0", n_envs=2, seed=0)
    try:
        model = SACMelts("MlpPolicy", subproc, **TINY)
        assert isinstance(model.env, VecContextObservation) and model.env.venv is subproc
        model.learn(160)
        # built after the first run: SB3 seeds torch's global generator when it builds a model
        twin = SACMelts("MlpPolicy", make_vec_env("MeltsPoint-v0", n_envs=2, seed=0), **TINY)  # ContextObservation
        twin.learn(160)
        assert model.replay_buffer.size() == 80 and model.logger.name_to_value["train/n_updates"] > 0
        np.testing.assert_array_equal(model.replay_buffer.transitions[:80], twin.replay_buffer.transitions[:80])
        np.testing.assert_array_equal(model.replay_buffer.episode_steps[:80], twin.replay_buffer.episode_steps[:80])
        for ours, theirs in zip(model.policy.parameters(), twin.policy.parameters(), strict=True):
            th.testing.assert_close(ours, theirs, rtol=0, atol=0)
        mean, _ = evaluate_policy(model, model.env, n_eval_episodes=2)
        assert np.isfinite(mean)
        model.save(tmp_path / "subproc")
        loaded = SACMelts.load(tmp_path / "subproc", env=subproc, device="cpu")
        assert isinstance(loaded.env, VecContextObservation)
        loaded.learn(40, reset_num_timesteps=False)
    finally:
        subproc.close()


def test_replay_buffer_windows_equal_the_acting_windows_of_the_vec_wrapper():
    recorder = Recorder(VecContextObservation(make_vec_env("MeltsPoint-v0", n_envs=2, seed=3), 4))
    model = SACMelts("MlpPolicy", recorder, **TINY)
    assert model.env is recorder  # the window in the chain is found: nothing added on top
    model.learn(160)  # 80 steps of each env (collected in train_freq chunks)
    layout, buffer = ContextLayout(4, 2, 4), model.replay_buffer
    n_checked = 0
    for slot in range(buffer.size()):
        for env in range(2):
            samples = buffer._get_samples(np.array([slot]), np.array([env]))
            contexts, masks = samples.contexts[0].numpy(), samples.context_masks[0].numpy()
            obs_t = recorder.seen[slot][env]
            next_obs = recorder.terminal[slot].get(env, recorder.seen[slot + 1][env])
            np.testing.assert_array_equal(masks[:-1], obs_t[layout.mask_slice])
            np.testing.assert_allclose(contexts[:-1], obs_t[layout.window_slice].reshape(4, -1), atol=1e-6)
            np.testing.assert_array_equal(masks[1:], next_obs[layout.mask_slice])
            np.testing.assert_allclose(contexts[1:], next_obs[layout.window_slice].reshape(4, -1), atol=1e-6)
            n_checked += 1
    assert n_checked == 160 and set(recorder.terminal[49]) == {0, 1}  # the episode ends (step 50) were checked


def test_vec_normalize_without_obs_normalisation_around_the_vec_wrapper():
    subproc = subproc_vec_env("melts_envs:MeltsPoint-v0", n_envs=2, seed=0)
    try:
        with pytest.raises(ValueError, match=r"VecNormalize\(VecContextObservation\(venv, context_size=4\), norm_obs=False"):
            SACMelts("MlpPolicy", VecNormalize(subproc, norm_obs=False), **TINY)
        normalized = VecNormalize(VecContextObservation(subproc, 4), norm_obs=False, norm_reward=True)
        model = SACMelts("MlpPolicy", normalized, **TINY).learn(80)
        assert model.get_vec_normalize_env() is normalized and np.isfinite(model.logger.name_to_value["train/critic_loss"])
        with pytest.raises(ValueError, match="norm_obs=True"):
            SACMelts("MlpPolicy", VecNormalize(VecContextObservation(subproc, 4), norm_obs=True), **TINY)
        with pytest.raises(ValueError, match="must be under VecNormalize, not over it"):
            VecContextObservation(VecNormalize(subproc, norm_obs=False), 4)
    finally:
        subproc.close()


def test_vec_wrapper_refuses_bad_actions_before_the_sub_envs_see_them():
    venv = VecContextObservation(make_vec_env("MeltsPoint-v0", n_envs=2, seed=0), 3)
    venv.reset()
    with pytest.raises(TypeError, match=r"actions must be a numeric array of shape \(2, 2\)"):
        venv.step([["a", "b"], ["c", "d"]])
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 2\) \(n_envs, action_dim\), got \(2,\)"):
        venv.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match=r"actions contain NaN \(env indices \[1\]\)"):
        venv.step(np.array([[0.0, 0.0], [np.nan, 0.0]], np.float32))
    with pytest.raises(RuntimeError, match="step_wait"):
        venv.step_wait()
    obs, *_ = venv.step(np.zeros((2, 2), np.float32))  # the refused calls changed nothing
    assert obs[:, ContextLayout(4, 2, 3).mask_slice].sum() == 2


def test_add_vec_context_refuses_mixed_and_mismatched_windows():
    wrapped = make_vec_env("MeltsPoint-v0", n_envs=2, wrapper_class=ContextObservation, wrapper_kwargs=dict(context_size=3))
    with pytest.raises(ValueError, match=r"context_size \[3\], the model 4"):
        add_vec_context(wrapped, 4)
    with pytest.raises(ValueError, match=r"context_size \[5\], the model 4"):
        add_vec_context(VecContextObservation(make_vec_env("MeltsPoint-v0", n_envs=2), 5), 4)
    mixed = DummyVecEnv([lambda: ContextObservation(gym.make("MeltsPoint-v0"), 4), lambda: gym.make("MeltsPoint-v0")])
    with pytest.raises(ValueError, match=r"Only sub-envs \[0\] of the VecEnv have a ContextObservation"):
        SACMelts("MlpPolicy", mixed, **TINY)
    with pytest.raises(ValueError, match="already have a ContextObservation"):
        VecContextObservation(wrapped, 3)
    with pytest.raises(TypeError, match="continuous 1-D Box action space"):
        VecContextObservation(make_vec_env("CartPole-v1", n_envs=1), 3)
    with pytest.raises(ValueError, match="context_size must be an integer >= 1"):
        VecContextObservation(make_vec_env("MeltsPoint-v0", n_envs=1), 0)


def test_context_observation_is_rebuilt_from_its_spec_and_checks_actions():
    env = ContextObservation(gym.make("MeltsPoint-v0", split="test"), 4)
    again = gym.make(env.spec)
    assert isinstance(again, ContextObservation) and again.context_size == 4 and again.unwrapped.split == "test"
    np.testing.assert_array_equal(again.reset(seed=1)[0], env.reset(seed=1)[0])
    pendulum = ContextObservation(gym.make("Pendulum-v1"), 2)
    pendulum.reset(seed=0)
    with pytest.raises(TypeError, match=r"action must be a numeric array of shape \(1,\), got list"):
        pendulum.step(["a"])
    with pytest.raises(ValueError, match=r"action must have shape \(1,\), got \(2,\)"):
        pendulum.step(np.zeros(2, np.float32))


@pytest.mark.parametrize("copier", [copy.deepcopy, lambda env: pickle.loads(pickle.dumps(env))], ids=["deepcopy", "pickle"])
def test_a_copied_context_observation_builds_its_own_windows(copier):
    """The evaluation callback deep-copies the eval env: a copy must keep filling its own window, like the original."""
    env = ContextObservation(gym.make("MeltsPoint-v0"), 3)
    env.reset(seed=0)
    env.step(np.full(2, 0.5, np.float32))
    twin = copier(env)
    rng = np.random.default_rng(0)
    for _ in range(5):
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        np.testing.assert_array_equal(twin.step(action)[0], env.step(action)[0])
    np.testing.assert_array_equal(twin.reset(seed=3)[0], env.reset(seed=3)[0])
    assert twin.step(np.zeros(2, np.float32))[0][ContextLayout(4, 2, 3).mask_slice].tolist() == [0, 0, 1]
