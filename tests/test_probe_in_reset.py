"""The baselines' exploratory prefix: ProbeInReset, and train.py giving it to baselines of a config with a prefix."""

from __future__ import annotations

import inspect

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import melts_envs  # noqa: F401
from sb3_melts.cli.envs import baseline_probe, make_env, zoo_env_wrapper
from sb3_melts.cli.config import ConfigError
from sb3_melts.cli.resolve import build_experiments
from sb3_melts.common.oracle import TaskInObservation
from sb3_melts.common.probes import DEFAULT_PROBE, ProbeInReset, env_probe_actions
from sb3_melts.melts.settings import TaskInferenceSettings

K = 5


def _episode(env: gym.Env, actions: np.ndarray, seed: int) -> tuple[list[float], list[np.ndarray], list[dict]]:
    obs, _ = env.reset(seed=seed, options={"task": env.unwrapped.tasks("test")[1]})
    rewards, observations, infos = [], [obs], []
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        rewards.append(float(reward))
        observations.append(obs)
        infos.append(info)
        if terminated or truncated:
            break
    return rewards, observations, infos


def test_probe_runs_in_reset_and_pays_its_rewards_with_the_first_step() -> None:
    plain = gym.make("MeltsPoint-v0", split="test")
    wrapped = ProbeInReset(gym.make("MeltsPoint-v0", split="test"), probe_steps=K, probe="random")
    table = env_probe_actions("random", K, plain.action_space)
    rng = np.random.default_rng(3)
    agent = rng.uniform(-1, 1, (400, 2)).astype(np.float32)
    want_rewards, want_obs, _ = _episode(plain, np.concatenate([table.astype(np.float32), agent]), seed=7)
    rewards, observations, infos = _episode(wrapped, agent, seed=7)
    np.testing.assert_allclose(observations[0], want_obs[K])  # the agent starts where the probe left the env
    np.testing.assert_allclose(observations[1:], want_obs[K + 1 :])
    assert len(rewards) == len(want_rewards) - K  # the episode's length counts the agent's steps
    assert infos[0]["probe_return"] == pytest.approx(sum(want_rewards[:K]))
    assert "probe_return" not in infos[1]
    np.testing.assert_allclose(rewards[0], want_rewards[K] + sum(want_rewards[:K]), rtol=1e-6)
    np.testing.assert_allclose(rewards[1:], want_rewards[K + 1 :], rtol=1e-6)
    assert sum(rewards) == pytest.approx(sum(want_rewards))  # the return counts every step, the probe's included


def test_probe_in_reset_passes_the_env_checkers_and_keeps_the_task() -> None:
    env = ProbeInReset(gym.make("MeltsCheetah8-v0"), probe_steps=K, probe="random")
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=False)
    oracle = TaskInObservation(ProbeInReset(gym.make("MeltsCheetah8-v0", split="test"), probe_steps=K))
    task = oracle.unwrapped.tasks("test")[9]
    obs, info = oracle.reset(seed=0, options={"task": task})
    assert info["task"] == task
    np.testing.assert_array_equal(obs[-oracle.task_dim :], oracle.encode_task(task))


def test_probe_in_reset_refuses_bad_input() -> None:
    with pytest.raises(ValueError, match="ProbeInReset's probe_steps must be an integer >= 1, got 0"):
        ProbeInReset(gym.make("MeltsPoint-v0"), probe_steps=0)
    with pytest.raises(ValueError, match="probe"):
        ProbeInReset(gym.make("MeltsPoint-v0"), probe_steps=3, probe="gait")  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="flat Box action space"):
        ProbeInReset(gym.make("CartPole-v1"), probe_steps=3)
    short = ProbeInReset(gym.make("MeltsPoint-v0", max_episode_steps=3), probe_steps=4)
    with pytest.raises(RuntimeError, match="ended inside the probe \\(step 3 of 4\\)"):
        short.reset(seed=0)


def _experiment(tmp_path, algo: str, probe_steps: object = K, probe: str = "random"):
    conf = tmp_path / "c.yml"
    conf.write_text(
        f"env: MeltsPoint-v0\nhyperparams: {{task_inference_kwargs: {{probe_steps: {probe_steps}, probe: {probe}}}}}\n"
    )
    (exp,), _ = build_experiments(["--conf", str(conf), "--algo", algo, "-n", "20"])
    return exp


@pytest.mark.parametrize("algo", ["sac_oracle", "sac"])
def test_baselines_of_a_prefix_config_run_the_same_probe(tmp_path, algo) -> None:
    exp = _experiment(tmp_path, algo)
    assert baseline_probe(exp) == (K, "random")
    env = make_env(exp, split="test")
    inner = env.env if algo == "sac_oracle" else env
    assert isinstance(inner, ProbeInReset) and inner.probe_steps == K and inner.probe == "random"
    assert isinstance(env, TaskInObservation) == (algo == "sac_oracle")
    wrapper = zoo_env_wrapper(exp)
    assert wrapper[0] == {"sb3_melts.common.probes.ProbeInReset": {"probe_steps": K, "probe": "random"}}
    assert wrapper[1:] == (["sb3_melts.common.oracle.TaskInObservation"] if algo == "sac_oracle" else [])


@pytest.mark.parametrize(
    "probe_steps, probe, match",
    [
        (3, "gait", r"task_inference_kwargs\['probe'\] must be one of \('sine', 'random'\), got 'gait'"),
        (-2, "random", r"task_inference_kwargs\['probe_steps'\] must be an integer >= 0, got -2"),
        ("x", "random", r"task_inference_kwargs\['probe_steps'\] must be an integer >= 0, got 'x'"),
    ],
)
def test_a_baselines_bad_probe_is_refused_before_the_run(tmp_path, probe_steps, probe, match) -> None:
    with pytest.raises(ConfigError, match=r"Bad hyperparameters for --algo sac_oracle \(SAC\): " + match):
        _experiment(tmp_path, "sac_oracle", probe_steps, probe)


def test_one_default_probe(tmp_path) -> None:
    conf = tmp_path / "c.yml"
    conf.write_text("env: MeltsPoint-v0\nhyperparams: {task_inference_kwargs: {probe_steps: 3}}\n")
    (exp,), _ = build_experiments(["--conf", str(conf), "--algo", "sac", "-n", "20"])
    default = inspect.signature(ProbeInReset).parameters["probe"].default
    assert baseline_probe(exp) == (3, DEFAULT_PROBE) and TaskInferenceSettings().probe == DEFAULT_PROBE == default


def test_melts_and_prefixless_configs_get_no_reset_probe(tmp_path) -> None:
    melts = _experiment(tmp_path, "melts_gauss")
    assert baseline_probe(melts)[0] == 0 and not isinstance(make_env(melts), ProbeInReset)
    plain = _experiment(tmp_path, "sac_oracle", probe_steps=0)
    assert baseline_probe(plain)[0] == 0 and zoo_env_wrapper(plain) == "sb3_melts.common.oracle.TaskInObservation"
