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
from sb3_melts.melts.algorithm import InferredTask
from sb3_melts.task_inference.priors import GaussianPrior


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

    class _Prior(GaussianPrior):  # a mixture prior of three clusters, as a fitted DPMM reports it
        fittable = True
        n_components = 3

    def __init__(self, clusters: str, replay_buffer=None) -> None:
        super().__init__(4 + 3 + 2)
        self.clusters = clusters  # "exact", "shuffled" or "split" (each base task in two clusters)
        self.prior = self._Prior(3)
        if replay_buffer is not None:
            self.replay_buffer = replay_buffer

    def infer_task(self, obs):
        obs = np.asarray(obs)
        onehot = obs[:, 4:7]
        clusters = onehot.argmax(axis=1)
        if self.clusters == "shuffled":
            clusters = np.random.default_rng(0).permutation(clusters)
        elif self.clusters == "split":
            clusters = 2 * clusters + (obs[:, 0] > 0)
        return InferredTask(onehot + 0.01, np.zeros_like(onehot), clusters)


def oracle_buffer(n_episodes: int = 12, length: int = 25, seed: int = 0):
    """A MeltsReplayBuffer of episodes of the 3 base tasks in turn, whose plain observations hold the oracle's one-hot
    features at 4:7 (as TaskInObservation's do): OracleClusterModel reads the true task from every packed window."""
    from gymnasium import spaces

    from sb3_melts.common.buffers import MeltsReplayBuffer
    from sb3_melts.common.wrappers import ContextLayout

    layout = ContextLayout(obs_dim=9, action_dim=2, context_size=4)
    flat = spaces.Box(-np.inf, np.inf, (layout.flat_dim,), np.float32)
    buffer = MeltsReplayBuffer(1000, flat, spaces.Box(-1, 1, (2,), np.float32), device="cpu", context_size=4)
    rng = np.random.default_rng(seed)
    for episode in range(n_episodes):
        task = episode % 3
        for t in range(length):
            obs = np.zeros((1, layout.flat_dim), np.float32)
            obs[0, :4] = rng.normal(size=4)
            obs[0, 4 + task] = 1.0
            done = np.array([t == length - 1])
            buffer.add(obs, obs, rng.uniform(-1, 1, (1, 2)), rng.normal(size=1), done, [{"base_task_id": task}])
    return buffer


def test_latents_come_with_their_log_variances():
    """evaluate_tasks keeps each scored window's posterior mean and log-variance, row for row (latent_noise.py reads
    both): the oracle model's means are its one-hot features + 0.01, its log-variances 0."""
    env = TaskInObservation(gym.make("MeltsPoint-v0", split="test"))
    tasks = env.unwrapped.tasks("test")[:6]
    result = evaluate_tasks(OracleClusterModel("exact"), env, tasks, seed=0, latent_points=40, latent_skip=5)
    assert result.latents.shape == result.latent_log_vars.shape == (40, 3)
    np.testing.assert_allclose(result.latent_log_vars, 0.0)
    expected = np.eye(3)[result.latent_base_task_ids] + 0.01
    np.testing.assert_allclose(result.latents, expected, rtol=1e-6)


@pytest.mark.parametrize("clusters", ["exact", "shuffled", "split"])
def test_cluster_scores_of_both_protocols(tmp_path, clusters):
    """Known clusterings, scored under both protocols: the test episodes (TaskInObservation's features) and the
    replay-buffer windows of the train tasks (the paper's Fig. 15 protocol; 300 stored transitions, 200 drawn)."""
    from sklearn.metrics import adjusted_rand_score, normalized_mutual_info_score

    env = TaskInObservation(gym.make("MeltsPoint-v0", split="test"))
    model = OracleClusterModel(clusters, oracle_buffer())
    model.num_timesteps = 0
    callback = MetaEvalCallback(env, eval_freq=100, log_path=str(tmp_path), latent_points=200, verbose=0)
    model.logger = Logger()
    model.get_env = lambda: None
    model.save = lambda path: open(path, "wb").close()
    callback.init_callback(model)
    callback.evaluate()
    records = model.logger.records
    with open(tmp_path / "eval.csv") as file:
        (row,) = list(csv.DictReader(file))
    data = np.load(tmp_path / "latents" / "latents_0.npz")
    assert data["buffer_latents"].shape == (200, 3) and data["latents"].shape == (200, 3)
    # each drawn window comes with the base task the buffer stored for it (the oracle's latent is that task's one-hot)
    np.testing.assert_array_equal(data["buffer_base_task_ids"], data["buffer_latents"].argmax(axis=1))
    for prefix, suffix in (("", ""), ("buffer_", "_buffer")):
        ids, found = data[f"{prefix}base_task_ids"], data[f"{prefix}clusters"]
        assert set(np.unique(ids)) == {0, 1, 2}
        ari, nmi, k_used = (float(row[f"dpmm_{name}{suffix}"]) for name in ("ari", "nmi", "k_used"))
        tb = f"eval/dpmm/{prefix}"
        assert [records[f"{tb}{name}"] for name in ("ari", "nmi", "k_used")] == pytest.approx([ari, nmi, k_used], abs=1e-6)
        if clusters == "exact":
            assert (k_used, ari, nmi) == (3, pytest.approx(1.0), pytest.approx(1.0))
        elif clusters == "shuffled":
            assert k_used == 3 and abs(ari) < 0.1 and nmi < 0.1
        else:  # each base task split in two: K used 6, scored as scikit-learn scores it
            assert k_used == 6 and 0.3 < ari < 0.8 and 0.6 < nmi < 0.9, (ari, nmi)
            assert ari == pytest.approx(adjusted_rand_score(ids, found))
            assert nmi == pytest.approx(normalized_mutual_info_score(ids, found))
    assert float(row["dpmm_k"]) == records["eval/dpmm/n_components"] == 3  # the prior's K, not the K used


class Logger:
    """What MetaEvalCallback needs of SB3's logger: the last value of each key."""

    def __init__(self):
        self.records = {}

    def record(self, key, value, exclude=None):
        self.records[key] = value

    def dump(self, step=0):
        pass


@pytest.mark.parametrize("shuffle", [False, True])
def test_cluster_scores_and_latent_dump(tmp_path, shuffle):
    env = TaskInObservation(gym.make("MeltsPoint-v0", split="test"))
    model = OracleClusterModel("shuffled" if shuffle else "exact")
    model.num_timesteps = 0
    callback = MetaEvalCallback(env, eval_freq=100, log_path=str(tmp_path), latent_points=200, verbose=0)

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


def test_buffer_protocol_windows_are_the_observations_the_policy_saw():
    """The paper's protocol packs replay-buffer windows back into observations: each one must be exactly the
    observation the policy acted on at that step, with the true base task of that step, drawn without repeats."""
    from stable_baselines3.common.callbacks import BaseCallback

    from sb3_melts import SACMelts
    from sb3_melts.common.evaluation import buffer_latents

    class Record(BaseCallback):
        def __init__(self):
            super().__init__()
            self.seen: list[tuple[np.ndarray, int]] = []

        def _on_step(self) -> bool:
            self.seen.append((self.model._last_obs[0].copy(), int(self.locals["infos"][0]["base_task_id"])))
            return True

    model = SACMelts(
        "MlpPolicy", gym.make("MeltsPoint-v0"), context_size=4, latent_dim=2, train_freq=230, learning_starts=1000, seed=0
    )
    record = Record()
    model.learn(230, callback=record, log_interval=None)

    class Spy:
        replay_buffer = model.replay_buffer

        def infer_task(self, observations):
            self.observations = observations
            # what the real model returns: float32 posteriors, the DPMM's int64 cluster ids
            latents = np.zeros((len(observations), 2), dtype=np.float32)
            return InferredTask(latents, latents, (observations[:, 0] > 0).astype(np.int64))

    spy = Spy()
    buffer_rng, global_rng = model.replay_buffer.rng.bit_generator.state, np.random.get_state()[1].copy()
    latents, ids, clusters = buffer_latents(spy, n_points=100, seed=3)
    # its own generator: the buffer's and numpy's global ones (training's draws) are left where they were
    assert model.replay_buffer.rng.bit_generator.state == buffer_rng
    np.testing.assert_array_equal(np.random.get_state()[1], global_rng)
    assert latents.shape == (100, 2) and ids.shape == clusters.shape == (100,) and clusters.dtype == np.int64
    recorded = np.stack([obs for obs, _ in record.seen])
    matches = [np.flatnonzero(np.all(recorded == row, axis=1)) for row in spy.observations]
    assert all(len(m) == 1 for m in matches)  # every packed window is one observation the policy saw
    steps = [int(m[0]) for m in matches]
    assert len(set(steps)) == 100  # without replacement
    assert ids.tolist() == [record.seen[t][1] for t in steps]  # with the base task of that step
    assert len(record.seen) == 230 and buffer_latents(spy, n_points=1000, seed=3)[0].shape == (230, 2)  # at most all
    again = buffer_latents(spy, n_points=100, seed=3)
    np.testing.assert_array_equal(again[1], ids)  # its own seeded draw
    assert buffer_latents(SAC("MlpPolicy", "MeltsPoint-v0"), 100) == (None, None, None)  # no task inference


def test_the_cluster_count_is_asked_of_the_prior_not_read_from_its_name() -> None:
    """dpmm_n_components asks the model's prior whether it is a fittable mixture (the LatentPrior protocol)."""
    from sb3_melts.common.evaluation import dpmm_n_components

    model = OracleClusterModel("exact")
    assert dpmm_n_components(model) == 3  # a mixture prior of no shipped class
    model.prior.fittable = False
    assert dpmm_n_components(model) is None
    model.prior = GaussianPrior(2)
    assert dpmm_n_components(model) is None
    del model.prior
    assert dpmm_n_components(model) is None  # a model without a prior (SAC)
