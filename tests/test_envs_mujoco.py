"""MuJoCo suites: checkers, observation layouts, rewards against hand computations, pickling, vector envs, render."""

import copy
import math
import pickle

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv

import melts_envs
from melts_envs import Task
from melts_envs.cheetah import CHEETAH_BASE_TASKS

PI = math.pi
ALL_CHEETAH = [b.name for b in CHEETAH_BASE_TASKS]

pytestmark = [
    pytest.mark.filterwarnings("ignore:.*Box .*infinity"),
    pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version"),
]


@pytest.mark.parametrize("env_id", melts_envs.REGISTERED_IDS)
def test_gymnasium_and_sb3_check_env(env_id):
    env = gym.make(env_id)
    # the NS ids are a wrapper around the suite: check the wrapper, the stationary ids the raw env
    gym_check_env(env if "NS-v0" in env_id else env.unwrapped, skip_render_check=True)
    sb3_check_env(gym.make(env_id), warn=False)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, env.action_space.shape, np.float32)
    assert env.observation_space.dtype == np.float32 and len(env.observation_space.shape) == 1
    env.close()


@pytest.mark.parametrize(
    ("env_id", "obs_dim", "act_dim", "steps"),
    [
        ("MeltsPoint-v0", 4, 2, 50),
        ("MeltsCheetah8-v0", 20, 6, 200),
        ("MeltsCheetahVel-v0", 20, 6, 200),
        ("MeltsCheetahDir-v0", 20, 6, 200),
        ("MeltsCheetahGoal2-v0", 20, 6, 200),
        ("MeltsCheetah4Seq-v0", 20, 6, 200),
        ("MeltsHopperVel-v0", 11, 3, 200),
        ("MeltsWalkerVel-v0", 17, 6, 200),
        ("MeltsAntGoalVel-v0", 29, 8, 200),
    ],
)
def test_dims_and_episode_length(env_id, obs_dim, act_dim, steps):
    for suite_id in (env_id, env_id.replace("-v0", "NS-v0")):
        env = gym.make(suite_id)
        assert env.observation_space.shape == (obs_dim,) and env.action_space.shape == (act_dim,)
        assert env.spec.max_episode_steps == steps
        obs, _ = env.reset(seed=0)
        assert obs.shape == (obs_dim,) and obs.dtype == np.float32
        env.close()


def test_cheetah_observation_layout():
    env = gym.make("MeltsCheetah8-v0").unwrapped
    env.reset(seed=0)
    obs, *_ = env.step(env.action_space.sample())
    qpos, qvel = env.data.qpos.copy(), env.data.qvel.copy()
    expected = np.concatenate([qpos[1:], qvel, [qpos[0], 0.0, 0.7 + qpos[1]]])
    np.testing.assert_allclose(obs, expected.astype(np.float32))
    # the last 3 entries are the torso body position of the current state
    mujoco.mj_forward(env.model, env.data)
    np.testing.assert_allclose(obs[17:], env.data.body("torso").xpos, atol=1e-6)


def test_cheetah_reset_noise_matches_reference():
    env = gym.make("MeltsCheetah8-v0").unwrapped
    dq, dv = [], []
    for seed in range(200):
        env.reset(seed=seed)
        dq.append(env.data.qpos - env.init_qpos)
        dv.append(env.data.qvel - env.init_qvel)
    dq, dv = np.array(dq), np.array(dv)
    assert np.abs(dq).max() <= 0.1 and np.abs(dq).max() > 0.09
    assert 0.08 < dv.std() < 0.12


# (base task, target, qpos entries, qvel entries, x velocity, expected task term in "reference" mode)
CHEETAH_CASES = [
    ("velocity_forward", 2.0, {}, {0: 3.0}, 0.0, -0.5),
    ("velocity_backward", -4.0, {}, {0: -1.0}, 0.0, -0.75),
    ("stand_back", -PI / 3, {2: -PI / 2}, {}, 0.0, -0.5),
    ("stand_front", PI / 4, {2: 0.0}, {}, 0.0, -1.0),
    ("goal_forward", 10.0, {0: 12.5}, {}, 0.0, -0.25),
    ("goal_backward", -20.0, {0: -5.0}, {}, 0.0, -0.75),
    ("flip_forward", 3 * PI, {}, {2: 2 * PI}, 0.0, -1.0 / 3.0),
    ("jump", 2.0, {}, {1: -1.0}, 0.0, -0.5),  # tracks |v_z|
    ("velocity", 1.5, {}, {0: 9.0}, 2.5, -1.0),  # finite-difference velocity, not normalised
    ("direction_backward", -1.0, {}, {0: 9.0}, 2.0, -2.0),
    ("direction_forward", 1.0, {}, {}, 2.0, 2.0),
]
# the paper's Table II: -|target - actual| with the signed quantity, no control cost
PAPER_TASK_TERM = {
    "velocity_forward": -1.0,
    "velocity_backward": -3.0,
    "stand_back": -PI / 6,
    "stand_front": -PI / 4,
    "goal_forward": -2.5,
    "goal_backward": -15.0,
    "flip_forward": -PI,
    "jump": -3.0,
}


@pytest.mark.parametrize(("name", "target", "qpos_set", "qvel_set", "x_velocity", "expected"), CHEETAH_CASES)
def test_cheetah_task_reward_by_hand(name, target, qpos_set, qvel_set, x_velocity, expected):
    action = np.array([0.5, -1.0, 0.0, 0.2, 0.0, 1.0])
    ctrl = -0.05 * (0.25 + 1.0 + 0.04 + 1.0)
    qpos, qvel = np.zeros(9), np.zeros(9)
    for i, v in qpos_set.items():
        qpos[i] = v
    for i, v in qvel_set.items():
        qvel[i] = v
    env = gym.make("MeltsCheetah8-v0", base_tasks=ALL_CHEETAH).unwrapped
    env.set_task(env.make_task(name, target))
    task_term, ctrl_term = env.task_reward(qpos, qvel, x_velocity, action)
    assert task_term == pytest.approx(expected) and ctrl_term == pytest.approx(ctrl)
    if name in PAPER_TASK_TERM:
        paper = gym.make("MeltsCheetah8-v0", reward_mode="paper").unwrapped
        paper.set_task(paper.make_task(name, target))
        assert paper.task_reward(qpos, qvel, x_velocity, action) == (pytest.approx(PAPER_TASK_TERM[name]), 0.0)


@pytest.mark.parametrize("name", ALL_CHEETAH)
def test_cheetah_step_reward_uses_post_step_state(name):
    env = gym.make("MeltsCheetah8-v0", base_tasks=ALL_CHEETAH).unwrapped
    task = next(t for t in env.tasks("test") if t.base_task == name)
    env.reset(seed=0, options={"task": task})
    rng = np.random.default_rng(1)
    env.set_state(env.init_qpos + rng.uniform(-0.3, 0.3, 9), rng.normal(0, 2.0, 9))
    action = rng.uniform(-1.2, 1.2, 6).astype(np.float32)
    x_before = env.data.qpos[0]
    _, reward, terminated, truncated, info = env.step(action)
    qpos, qvel = env.data.qpos, env.data.qvel
    x_velocity = (qpos[0] - x_before) / 0.05
    a = np.clip(action.astype(np.float64), -1, 1)
    target = task.target[0]
    actual = {
        "velocity_forward": qvel[0],
        "velocity_backward": qvel[0],
        "stand_back": qpos[2],
        "stand_front": qpos[2],
        "goal_forward": qpos[0],
        "goal_backward": qpos[0],
        "flip_forward": qvel[2],
        "jump": abs(qvel[1]),
        "velocity": x_velocity,
    }
    if name.startswith("direction"):
        expected = target * x_velocity
    elif name == "velocity":
        expected = -abs(x_velocity - target)
    else:
        expected = -abs(actual[name] - target) / abs(target)
    assert reward == pytest.approx(expected - 0.05 * float(a @ a))
    assert info["x_velocity"] == pytest.approx(x_velocity) and info["task"] == task
    assert terminated is False and truncated is False


def test_paper_mode_only_for_table_ii_tasks():
    with pytest.raises(ValueError, match="reward_mode='paper' exists only for the paper's Table II tasks"):
        gym.make("MeltsCheetahVel-v0", reward_mode="paper")
    with pytest.raises(ValueError, match=r"Unknown reward_mode 'normalised'.*\['reference', 'paper'\]"):
        gym.make("MeltsCheetah8-v0", reward_mode="normalised")


@pytest.mark.parametrize("env_id", melts_envs.STATIONARY_IDS)
def test_every_suite_takes_reward_mode(env_id):
    assert gym.make(env_id, reward_mode="reference").unwrapped.tasks("train")
    if env_id in ("MeltsCheetah8-v0", "MeltsCheetahGoal2-v0", "MeltsCheetah4Seq-v0"):
        assert gym.make(env_id, reward_mode="paper").unwrapped.reward_mode == "paper"
    else:
        with pytest.raises(ValueError, match="reward_mode"):
            gym.make(env_id, reward_mode="paper")


def test_cheetah8_grid_and_ids_follow_c8():
    env = gym.make("MeltsCheetah8-v0").unwrapped
    assert env.base_tasks == (
        "velocity_forward",
        "velocity_backward",
        "stand_back",
        "stand_front",
        "goal_forward",
        "goal_backward",
        "flip_forward",
        "jump",
    )
    ranges = {
        "velocity_forward": (1, 5),
        "velocity_backward": (-5, -1),
        "stand_back": (-PI / 2, -PI / 6),
        "stand_front": (PI / 6, PI / 2),
        "goal_forward": (5, 25),
        "goal_backward": (-25, -5),
        "flip_forward": (2 * PI, 4 * PI),
        "jump": (1.5, 3),
    }
    for name, (low, high) in ranges.items():
        targets = sorted(t.target[0] for t in env.tasks("train") + env.tasks("test") if t.base_task == name)
        np.testing.assert_allclose(targets, np.linspace(low, high, 15))


@pytest.mark.parametrize("env_id", ["MeltsHopperVel-v0", "MeltsWalkerVel-v0"])
def test_velocity_suites_reward_alive_bonus_and_termination(env_id):
    # a wide target range: the reference's Hopper would have paid an alive bonus of 3 here
    env = gym.make(env_id, target_range=(0.0, 3.0)).unwrapped
    task = env.make_task("velocity", 2.5)
    obs, _ = env.reset(seed=0, options={"task": task})
    qpos, qvel = env.data.qpos, env.data.qvel
    n_qpos = qpos.size
    np.testing.assert_allclose(obs, np.concatenate([qpos[1:], np.clip(qvel, -10, 10)]).astype(np.float32))
    action = np.full(env.action_space.shape, 0.5, np.float32)
    x_before = qpos[0]
    obs, reward, terminated, _, info = env.step(action)
    x_velocity = (qpos[0] - x_before) / env.dt
    assert env.dt == pytest.approx(0.008)
    assert info["reward_survive"] == 1.0 and terminated is False
    expected = -abs(x_velocity - 2.5) + 1.0 - 1e-3 * float(action.astype(np.float64) @ action.astype(np.float64))
    assert reward == pytest.approx(expected)
    assert obs.shape == (n_qpos - 1 + qvel.size,)
    # fall over: gymnasium v5's healthy rules end the episode and the alive bonus is 0
    fallen = env.init_qpos.copy()
    fallen[1] = 0.3
    env.set_state(fallen, np.zeros_like(qvel))
    _, _, terminated, _, info = env.step(np.zeros(env.action_space.shape, np.float32))
    assert terminated is True and info["reward_survive"] == 0.0
    no_term = gym.make(env_id, terminate_when_unhealthy=False).unwrapped
    no_term.reset(seed=0)
    no_term.set_state(fallen, np.zeros_like(qvel))
    assert no_term.step(np.zeros(env.action_space.shape, np.float32))[2] is False


def test_cheetah_is_halfcheetah_v5_to_the_bit_without_the_settotalmass_warning(tmp_path, monkeypatch, capfd):
    monkeypatch.chdir(tmp_path)  # mujoco writes its warnings into ./MUJOCO_LOG.TXT
    env = gym.make("MeltsCheetah8-v0").unwrapped
    out = capfd.readouterr()
    if int(mujoco.__version__.split(".")[0]) >= 4:
        assert "settotalmass" not in out.out + out.err and not (tmp_path / "MUJOCO_LOG.TXT").exists()
    ref = gym.make("HalfCheetah-v5").unwrapped
    for field in ("body_mass", "body_inertia", "body_subtreemass", "dof_M0", "dof_invweight0", "actuator_acc0"):
        np.testing.assert_array_equal(getattr(env.model, field), getattr(ref.model, field), err_msg=field)
    env.reset(seed=0)
    ref.reset(seed=0)
    ref.set_state(env.data.qpos.copy(), env.data.qvel.copy())
    rng = np.random.default_rng(0)
    for _ in range(100):
        action = rng.uniform(-1, 1, 6)
        env.step(action)
        ref.step(action)
    np.testing.assert_array_equal(env.data.qpos, ref.data.qpos)
    np.testing.assert_array_equal(env.data.qvel, ref.data.qvel)


@pytest.mark.parametrize("env_id", ["MeltsCheetah8-v0", "MeltsHopperVel-v0", "MeltsAntGoalVel-v0"])
def test_nan_or_misshaped_action_is_rejected_before_it_reaches_mujoco(env_id):
    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    n = env.action_space.shape[0]
    with pytest.raises(ValueError, match="action contains NaN"):
        env.step(np.full(n, np.nan))
    with pytest.raises(ValueError, match=rf"action must have shape \({n},\), got \({n + 1},\)"):
        env.step(np.zeros(n + 1))
    assert np.all(np.isfinite(env.data.qpos)) and np.all(np.isfinite(env.data.ctrl))
    obs, reward, *_ = env.step(np.full(n, np.inf))  # clipped to 1 like any out-of-range action
    np.testing.assert_array_equal(env.data.ctrl, np.ones(n))
    assert np.all(np.isfinite(obs)) and type(reward) is float


@pytest.mark.parametrize("name", ["goal", "velocity"])
def test_ant_observation_and_reward_by_hand(name):
    env = gym.make("MeltsAntGoalVel-v0").unwrapped
    task = next(t for t in env.tasks("train") if t.base_task == name)
    obs, _ = env.reset(seed=0, options={"task": task})
    np.testing.assert_allclose(obs, np.concatenate([env.data.qpos, env.data.qvel]).astype(np.float32))
    assert abs(obs[0]) < 0.11 and abs(obs[1]) < 0.11  # x, y are observed
    action = np.linspace(-1.0, 1.0, 8).astype(np.float32)
    obs, reward, terminated, _, _ = env.step(action)
    qpos, qvel = env.data.qpos, env.data.qvel
    quantity = qpos[:2] if name == "goal" else qvel[:2]
    target = np.array(task.target)
    expected = -float((quantity - target) @ (quantity - target)) / float(target @ target)
    assert reward == pytest.approx(expected - 0.05 * float(action.astype(np.float64) @ action.astype(np.float64)))
    assert terminated is False
    # explicit numbers: velocity target (2, 0), actual (1, 1): -(1 + 1) / 4 = -0.5
    env.set_task(env.make_task("velocity", (2.0, 0.0)))
    q, v = np.zeros(15), np.zeros(14)
    v[:2] = (1.0, 1.0)
    assert env.task_reward(q, v, np.zeros(8)) == (pytest.approx(-0.5), 0.0)
    with pytest.raises(ValueError, match="norm in \\[1, 3\\]"):
        env.make_task("velocity", (0.5, 0.0))


def test_ant_split_uses_the_four_axis_directions():
    env = gym.make("MeltsAntGoalVel-v0").unwrapped
    goals = [t.target for t in env.tasks("train") + env.tasks("test") if t.base_task == "goal"]
    directions = {(float(np.sign(x)), float(np.sign(y))) for x, y in goals}
    assert directions == {(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)}


@pytest.mark.parametrize(
    "env_id", ["MeltsCheetah8-v0", "MeltsAntGoalVel-v0", "MeltsHopperVel-v0", "MeltsPointNS-v0", "MeltsCheetah4Seq-v0"]
)
def test_pickle_and_deepcopy_rebuild_an_equivalent_env(env_id):
    kwargs = {"switch_every": 2} if env_id.endswith("NS-v0") else {}
    env = gym.make(env_id, task_seed=3, **kwargs)
    action = np.full(env.action_space.shape, 0.3, np.float32)

    def rollout(e):
        obs, info = e.reset(seed=5)
        steps = [e.step(action) for _ in range(5)]  # rewards, task switches and dynamics must carry over too
        return obs, info, [(o, r, i["task"], i.get("task_switched")) for o, r, _, _, i in steps]

    obs, info, steps = rollout(env)
    for clone in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
        assert clone.unwrapped.tasks("train") == env.unwrapped.tasks("train")
        assert clone.unwrapped.tasks("test") == env.unwrapped.tasks("test")
        clone_obs, clone_info, clone_steps = rollout(clone)
        np.testing.assert_array_equal(clone_obs, obs)
        assert clone_info["task"] == info["task"]
        for (o, r, task, switched), (co, cr, ctask, cswitched) in zip(steps, clone_steps, strict=True):
            np.testing.assert_array_equal(co, o)
            assert (cr, ctask, cswitched) == (r, task, switched)
        clone.close()
    if kwargs:
        assert any(s[3] for s in steps)


def test_subproc_vec_env_with_two_envs():
    vec = make_vec_env("melts_envs:MeltsCheetah8-v0", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    try:
        tasks = vec.env_method("tasks", "test", indices=[0])[0]
        vec.set_options([{"task": tasks[0]}, {"task": tasks[-1]}])
        obs = vec.reset()
        assert obs.shape == (2, 20) and obs.dtype == np.float32
        assert [i["task"] for i in vec.reset_infos] == [tasks[0], tasks[-1]]
        obs, rewards, dones, infos = vec.step(np.zeros((2, 6), np.float32))
        assert rewards.shape == (2,) and not dones.any()
        assert [i["base_task_id"] for i in infos] == [tasks[0].base_task_id, tasks[-1].base_task_id]
        assert isinstance(infos[0]["task"], Task)
    finally:
        vec.close()


@pytest.mark.render
@pytest.mark.parametrize("env_id", ["MeltsCheetah8-v0", "MeltsAntGoalVel-v0"])
def test_render_rgb_array_coloured_by_base_task(env_id):
    env = gym.make(env_id, render_mode="rgb_array", width=64, height=48)
    first, last = env.unwrapped.tasks("train")[0], env.unwrapped.tasks("train")[-1]
    assert first.base_task_id != last.base_task_id
    frames = []
    for task in (first, last):
        env.reset(seed=0, options={"task": task})
        frame = env.render()
        assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8
        frames.append(frame.astype(int))
    # same pose (same seed), different base task: the robot's colour differs
    assert np.abs(frames[0] - frames[1]).sum() > 1000
    env.close()
