"""MetaEvalCallback and the evaluation functions against hand-run rollouts of fixed policies."""

from __future__ import annotations

import csv
import math
import os

import gymnasium as gym
import melts_envs  # noqa: F401
import numpy as np
import pytest
from stable_baselines3 import SAC

from sb3_melts.common.callbacks import MetaEvalCallback
from sb3_melts.common.evaluation import evaluate_tasks, format_return_table, steps_to_recover, write_return_table
from sb3_melts.common.oracle import TaskInObservation


class LinearPolicy:
    """A fixed deterministic policy a = tanh(W obs) (stochastic: plus seeded noise)."""

    def __init__(self, obs_dim: int, seed: int = 0) -> None:
        self.weights = np.random.default_rng(seed).normal(size=(2, obs_dim)).astype(np.float32)
        self.rng = np.random.default_rng(seed + 1)

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        action = np.tanh(self.weights @ np.asarray(obs, dtype=np.float32))
        if not deterministic:
            action = np.clip(action + 0.3 * self.rng.normal(size=2), -1, 1)
        return action.astype(np.float32), state


def hand_return(env: gym.Env, policy: LinearPolicy, task, seed: int) -> tuple[float, list[float], list[int]]:
    obs, _ = env.reset(seed=seed, options={"task": task})
    rewards, switches, done = [], [], False
    while not done:
        action, _ = policy.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(action)
        if info.get("task_switched"):
            switches.append(len(rewards))
        rewards.append(float(reward))
        done = terminated or truncated
    return float(np.sum(rewards)), rewards, switches


def test_steps_to_recover_definition():
    # 20 bad steps, then the new task is solved: the 10-step average closes 90 % of the gap at k = 19
    assert steps_to_recover(np.r_[-np.ones(20), np.zeros(40)], window=10, fraction=0.9) == 19
    assert steps_to_recover(np.r_[-np.ones(20), np.zeros(40)], window=10, fraction=1.0) == 20
    assert steps_to_recover(np.full(40, -0.3), window=10) == 0  # adapted at once
    assert steps_to_recover(np.linspace(-1, 0, 30), window=5) > 15  # slow linear recovery
    assert math.isnan(steps_to_recover(np.zeros(15), window=10))  # too short to tell
    with pytest.raises(ValueError, match="window"):
        steps_to_recover(np.zeros(30), window=0)
    with pytest.raises(ValueError, match="fraction"):
        steps_to_recover(np.zeros(30), fraction=1.5)


def test_zero_shot_numbers_match_hand_run():
    env = gym.make("MeltsPoint-v0", split="test")
    policy = LinearPolicy(4)
    tasks = env.unwrapped.tasks("test")
    result = evaluate_tasks(policy, env, seed=7)
    expected = np.array([hand_return(env, policy, task, seed=7 + i)[0] for i, task in enumerate(tasks)])
    np.testing.assert_allclose(result.returns, expected, rtol=1e-12)
    assert result.mean == pytest.approx(expected.mean())
    ids = np.array([t.base_task_id for t in tasks])
    for i, name in enumerate(env.unwrapped.base_tasks):
        assert result.per_base_task()[name] == pytest.approx(expected[ids == i].mean())
    table = format_return_table(result)
    assert "| **all** | 30 |" in table and f"{expected.mean():.2f}" in table
    # several episodes per task: the mean of episodes reset with seeds seed + 1000 j + i
    two = evaluate_tasks(policy, env, tasks[:3], n_episodes=2, seed=7)
    hand = [np.mean([hand_return(env, policy, t, 7 + 1000 * j + i)[0] for j in range(2)]) for i, t in enumerate(tasks[:3])]
    np.testing.assert_allclose(two.returns, hand)


def test_few_shot_carries_state_across_episodes():
    calls = []

    class Counting(LinearPolicy):
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            calls.append((bool(episode_start[0]), state, deterministic))
            action, _ = super().predict(obs, deterministic=deterministic)
            return action, (0 if state is None else state) + 1

    env = gym.make("MeltsPoint-v0", split="test")
    task = env.unwrapped.tasks("test")[0]
    result = evaluate_tasks(Counting(4), env, [task], few_shot=2, seed=0)
    few = calls[50:]  # after the zero-shot episode: 2 exploration episodes + 1 evaluated
    assert len(few) == 150
    assert [c[0] for c in few].count(True) == 1 and few[0][0]  # episode_start only at the first step
    assert few[-1][1] == 149  # the state was carried through all three episodes
    assert all(not c[2] for c in few[:100]) and all(c[2] for c in few[100:])  # explore, then deterministic
    assert result.few_shot_returns is not None and result.few_shot_returns.shape == (1,)


def test_non_stationary_segments_match_hand_run():
    env = gym.make("MeltsPointNS-v0", split="test", switch_every=20)
    policy = LinearPolicy(4, seed=3)
    tasks = env.unwrapped.tasks("test")[:4]
    result = evaluate_tasks(policy, env, tasks, seed=11, recovery_window=6)
    segments, recoveries = [], []
    for i, task in enumerate(tasks):
        _, rewards, switches = hand_return(env, policy, task, 11 + i)
        assert switches == [20, 40]  # 50-step episodes, a switch every 20 steps
        for start, stop in zip(switches, [*switches[1:], 50], strict=True):
            segments.append(sum(rewards[start:stop]))
            recoveries.append(steps_to_recover(np.array(rewards[start:stop]), window=6))
    np.testing.assert_allclose(result.switch_returns, segments)
    np.testing.assert_allclose(result.switch_recovery, recoveries)  # NaN for the 10-step last segments
    assert np.isnan(result.switch_recovery[1]) and not np.isnan(result.switch_recovery[0])


class OracleClusterModel(LinearPolicy):
    """Reads the true base task from the oracle features: clusters are perfect (or shuffled)."""

    class _Prior:
        n_components = 3

    def __init__(self, shuffle: bool) -> None:
        super().__init__(4 + 3 + 2)
        self.shuffle = shuffle
        self.prior = self._Prior()
        self.prior_name = "dpmm"

    def infer_task(self, obs):
        onehot = np.asarray(obs)[:, 4:7]
        clusters = onehot.argmax(axis=1)
        if self.shuffle:
            clusters = np.random.default_rng(0).permutation(clusters)
        return onehot + 0.01, clusters


@pytest.mark.parametrize("shuffle", [False, True])
def test_cluster_scores_and_latent_dump(tmp_path, shuffle):
    env = TaskInObservation(gym.make("MeltsPoint-v0", split="test"))
    model = OracleClusterModel(shuffle)
    model.num_timesteps = 0
    callback = MetaEvalCallback(env, eval_freq=100, log_path=str(tmp_path), latent_points=200, verbose=0)

    class Logger:
        def __init__(self):
            self.records = {}

        def record(self, key, value, exclude=None):
            self.records[key] = value

        def dump(self, step=0):
            pass

    model.logger = Logger()
    model.get_env = lambda: None
    model.save = lambda path: open(path, "wb").close()
    callback.init_callback(model)
    callback.evaluate()
    records = model.logger.records
    assert records["eval/dpmm/n_components"] == 3
    if shuffle:
        assert abs(records["eval/dpmm/ari"]) < 0.1 and records["eval/dpmm/nmi"] < 0.1
    else:
        assert records["eval/dpmm/ari"] == pytest.approx(1.0) and records["eval/dpmm/nmi"] == pytest.approx(1.0)
    data = np.load(tmp_path / "latents" / "latents_0.npz")
    assert data["latents"].shape == (200, 3) and data["clusters"].shape == (200,)
    assert list(data["base_tasks"]) == ["goal", "velocity", "ring"]


def test_callback_during_learn_writes_csv_and_best_model(tmp_path):
    env = gym.make("MeltsPoint-v0")
    model = SAC("MlpPolicy", env, learning_starts=50, policy_kwargs={"net_arch": [16]}, seed=0)
    eval_env = gym.make("MeltsPoint-v0", split="test")
    callback = MetaEvalCallback(eval_env, eval_freq=60, log_path=str(tmp_path), seed=5, verbose=0)
    model.learn(150, callback=callback)
    with open(tmp_path / "eval.csv") as file:
        rows = list(csv.DictReader(file))
    assert [int(r["timesteps"]) for r in rows] == [60, 120, 150]  # every 60 steps and once at the end
    hand = [hand_return(eval_env, model, t, 5 + i)[0] for i, t in enumerate(eval_env.unwrapped.tasks("test"))]
    assert float(rows[-1]["return_mean"]) == pytest.approx(np.mean(hand), rel=1e-5)
    assert float(rows[-1]["return/ring"]) == pytest.approx(np.mean(hand[20:]), rel=1e-5)
    with open(tmp_path / "eval_tasks.csv") as file:
        task_rows = list(csv.DictReader(file))
    assert len(task_rows) == 3 * 30
    assert (tmp_path / "best_model.zip").exists()
    assert callback.best_mean_return == pytest.approx(max(float(r["return_mean"]) for r in rows), rel=1e-5)
    csv_path, _ = write_return_table(callback.last_result, str(tmp_path))
    with open(csv_path) as file:
        assert len(list(csv.DictReader(file))) == 30


def test_oracle_wrapper_features_follow_switches():
    env = TaskInObservation(gym.make("MeltsPointNS-v0", switch_every=10))
    assert env.observation_space.shape == (4 + 3 + 2,)
    obs, info = env.reset(seed=0)
    np.testing.assert_allclose(obs[4:], env.encode_task(info["task"]))
    for _ in range(15):
        obs, _, _, _, info = env.step(env.action_space.sample())
        assert obs[4 + info["base_task_id"]] == 1.0 and obs[4:7].sum() == 1.0
        np.testing.assert_allclose(obs[7 : 7 + len(info["task"].target)], info["task"].target, rtol=1e-6)
    with pytest.raises(TypeError, match="task-suite"):
        TaskInObservation(gym.make("Pendulum-v1"))


def test_video_captions_show_the_current_base_task(tmp_path):
    import imageio.v3 as iio

    from sb3_melts.common.video import _pick_tasks, caption_frame, record_videos

    frame = caption_frame(np.zeros((64, 64, 3), np.uint8), "goal [1.00, 0.50] | step 3")
    assert frame.shape[0] % 16 == 0 and frame.shape[1] % 16 == 0 and frame.shape[1] >= 256
    assert frame[:32].max() > 200 and frame[40:].max() == 0  # light text in the caption band only
    env_fn = lambda: gym.make("MeltsPointNS-v0", split="test", switch_every=20, render_mode="rgb_array")  # noqa: E731
    tasks = env_fn().unwrapped.tasks("test")
    assert [t.base_task for t in _pick_tasks(tasks, 4)] == ["goal", "velocity", "ring", "goal"]
    paths = record_videos(LinearPolicy(4), env_fn, tasks, 2, str(tmp_path))
    assert [os.path.basename(p) for p in paths] == ["0_goal.mp4", "1_velocity.mp4"]
    frames = iio.imread(paths[0])
    assert frames.shape[0] == 51  # the reset frame and 50 steps
    assert frames[:, :32].mean() < frames[:, 40:].mean()  # a dark caption band over the white arena


def test_best_model_is_replaced_atomically(tmp_path):
    """A crash while best_model.zip is rewritten (here: the write fails half-way) leaves the previous best intact."""
    model = SAC("MlpPolicy", gym.make("MeltsPoint-v0"), learning_starts=50, policy_kwargs={"net_arch": [8]}, seed=0)
    eval_env = gym.make("MeltsPoint-v0", split="test")
    tasks = eval_env.unwrapped.tasks("test")[:2]
    callback = MetaEvalCallback(eval_env, eval_freq=0, log_path=str(tmp_path), tasks=tasks, verbose=0)
    model.learn(60, callback=callback)
    best = tmp_path / "best_model.zip"
    before = best.read_bytes()

    def broken_save(path, *args, **kwargs):  # as SB3 names it, then dies mid-write
        with open(path if str(path).endswith(".zip") else f"{path}.zip", "wb") as file:
            file.write(before[:100])
        raise OSError("disk full")

    model.save = broken_save
    callback.best_mean_return = -math.inf
    with pytest.raises(OSError, match="disk full"):
        callback.evaluate()
    assert best.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["best_model.zip", "eval.csv", "eval_tasks.csv", "evaluations.npz"]  # no tmp
    SAC.load(best)


def test_gymnasium_record_video_works_with_the_plots_extra(tmp_path):
    """gymnasium's RecordVideo needs moviepy: the plots extra brings it."""
    import configparser

    setup = configparser.ConfigParser()
    setup.read(os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "setup.cfg"))
    assert "moviepy" in setup["options.extras_require"]["plots"]
    pytest.importorskip("moviepy", reason="moviepy comes with the extra sb3-melts[plots]")
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(gym.make("MeltsPoint-v0", render_mode="rgb_array"), str(tmp_path), disable_logger=True)
    env.reset(seed=0)
    for _ in range(50):
        env.step(env.action_space.sample())
    env.close()
    (video,) = [f for f in os.listdir(tmp_path) if f.endswith(".mp4")]
    assert os.path.getsize(tmp_path / video) > 1000
