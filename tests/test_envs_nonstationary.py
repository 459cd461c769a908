"""Non-stationary switching (wrapper and NS ids) and the sequential MeltsCheetah4Seq-v0 stream."""

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest

import melts_envs
from melts_envs import NonStationary
from melts_envs.cheetah import SEQ4_PHASES


def _rollout(env, n_steps, seed=0, options=None):
    _, info = env.reset(seed=seed, options=options)
    tasks, flags = [info["task"]], [info["task_switched"]]
    for _ in range(n_steps):
        _, _, terminated, truncated, info = env.step(env.action_space.sample() * 0)
        tasks.append(info["task"])
        flags.append(info["task_switched"])
        assert not (terminated or truncated)
    return tasks, flags


@pytest.mark.parametrize("split", ["train", "test"])
def test_switch_every_timing_and_new_task_from_the_split(split):
    env = NonStationary(gym.make("MeltsPoint-v0", split=split, max_episode_steps=1000), switch_every=7)
    tasks, flags = _rollout(env, 40)
    # entry 0 is the reset; entry k the k-th step: switches on steps 7, 14, ... (0-based step index 7 -> entry 8)
    switched_steps = [k - 1 for k in range(1, len(flags)) if flags[k]]
    assert switched_steps == [7, 14, 21, 28, 35]
    assert flags[0] is False
    split_tasks = set(env.unwrapped.tasks(split))
    for k in range(1, len(tasks)):
        assert (tasks[k] != tasks[k - 1]) == flags[k]  # a switch always changes the task, and only a switch does
        assert tasks[k] in split_tasks
    # the reward of a switched step already belongs to the new task
    assert env.unwrapped.task == tasks[-1]


def test_switch_can_change_the_base_task_and_reward_follows_the_new_task():
    env = NonStationary(gym.make("MeltsPoint-v0", max_episode_steps=1000), switch_every=5)
    env.reset(seed=0)
    base_ids = set()
    for _ in range(200):
        action = np.array([0.3, -0.2], np.float32)
        _, reward, _, _, info = env.step(action)
        base_ids.add(info["base_task_id"])
        p, v = env.unwrapped._obs()[:2].astype(np.float64), env.unwrapped._obs()[2:].astype(np.float64)
        expected = env.unwrapped.task_reward(tuple(p), tuple(v), (0.3, -0.2))
        assert reward == pytest.approx(expected, abs=1e-5)
    assert base_ids == {0, 1, 2}


def test_switch_prob_is_seeded_and_roughly_right():
    env = NonStationary(gym.make("MeltsPoint-v0", max_episode_steps=5000), switch_prob=0.1)
    tasks_a, flags_a = _rollout(env, 2000, seed=4)
    tasks_b, flags_b = _rollout(env, 2000, seed=4)
    assert flags_a == flags_b and tasks_a == tasks_b
    n_switches = sum(flags_a)
    assert 140 < n_switches < 260  # Binomial(1999, 0.1): mean 200, sd 13
    assert all((tasks_a[k] != tasks_a[k - 1]) == flags_a[k] for k in range(1, len(tasks_a)))
    _, flags_c = _rollout(env, 2000, seed=5)
    assert flags_c != flags_a


def test_ns_ids_default_to_sixty_steps_and_draw_from_their_split():
    env = gym.make("MeltsCheetah8NS-v0", split="test")
    assert env.spec.max_episode_steps == 200
    test_tasks = set(env.unwrapped.tasks("test"))
    tasks, flags = _rollout(env, 199, seed=1)
    assert [k - 1 for k in range(1, len(flags)) if flags[k]] == [60, 120, 180]
    assert set(tasks) <= test_tasks and len(set(tasks)) == 4
    prob_env = gym.make("MeltsPointNS-v0", switch_prob=0.5)
    assert prob_env.unwrapped.spec.kwargs["switch_prob"] == 0.5
    _, flags = _rollout(prob_env, 49)
    assert 10 < sum(flags) < 40


def test_wrapper_split_overrides_the_env_split():
    env = NonStationary(gym.make("MeltsCheetahGoal2-v0", max_episode_steps=500), switch_every=3, split="test")
    train_task = env.unwrapped.tasks("train")[0]
    tasks, _ = _rollout(env, 30, options={"task": train_task})
    assert tasks[0] == train_task
    assert set(tasks[4:]) <= set(env.unwrapped.tasks("test"))


def test_reset_starts_a_fresh_task_after_switches():
    env = gym.make("MeltsPointNS-v0", switch_every=2)
    _, info_a = env.reset(seed=9)
    for _ in range(10):
        env.step(env.action_space.sample())
    _, info_b = env.reset(seed=9)
    assert info_a["task"] == info_b["task"] and info_b["task_switched"] is False
    # the switch clock restarts with the episode (10 steps ago it was due every 2 steps)
    flags = [env.step(env.action_space.sample())[4]["task_switched"] for _ in range(3)]
    assert flags == [False, False, True]


def _seq(**kwargs):
    return gym.make("MeltsCheetah4Seq-v0", **kwargs).unwrapped


def test_sequential_phase_boundaries_follow_the_env_step_counter():
    env = _seq(phase_steps=5)
    env.reset(seed=0)
    seen = []
    for _phase_index in range(6):
        _, info = env.reset()
        seen.append((env.total_steps, info["phase"], info["base_task_id"]))
        assert info["task"] in env.phase_tasks()
        for _ in range(5):
            _, _, _, _, step_info = env.step(np.zeros(6, np.float32))
            # the episode keeps its task even when the counter crosses a phase boundary
            assert step_info["task"] == info["task"]
    assert [s[0] for s in seen] == [0, 5, 10, 15, 20, 25]
    assert [s[2] for s in seen] == [0, 1, 2, 3, 3, 3]  # run forward, run back, front stand, goal in front, then stay
    assert [env.base_tasks[s[2]] for s in seen[:4]] == list(SEQ4_PHASES)


def test_sequential_cycle_start_step_and_mid_phase_reset():
    env = _seq(phase_steps=4, cycle=True, start_step=14)
    assert env.phase == 3
    env.reset(seed=0)
    for _ in range(2):
        env.step(np.zeros(6, np.float32))
    assert env.total_steps == 16 and env.phase == 0
    assert env.reset()[1]["base_task_id"] == 0
    env.reset(seed=123)  # reseeding does not reset the counter
    assert env.total_steps == 16


def test_sequential_copy_keeps_the_step_counter():
    env = _seq(phase_steps=3)
    env.reset(seed=0)
    for _ in range(7):
        env.step(np.zeros(6, np.float32))
    for clone in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
        assert clone.total_steps == 7 and clone.phase == 2 and clone.phase_steps == 3


def test_sequential_tasks_are_cheetah8_train_targets_and_train_equals_test():
    env = _seq(task_seed=2)
    c8 = gym.make("MeltsCheetah8-v0", task_seed=2).unwrapped
    assert env.tasks("train") == env.tasks("test")
    for phase, name in enumerate(SEQ4_PHASES):
        phase_targets = [t.target for t in env.phase_tasks(phase)]
        assert len(phase_targets) == 10
        assert phase_targets == [t.target for t in c8.tasks("train") if t.base_task == name]
    # evaluation may set any of the 40 tasks whatever the phase
    last = env.tasks("test")[-1]
    assert env.reset(seed=0, options={"task": last})[1]["task"] == last


def test_sequential_bad_arguments():
    with pytest.raises(ValueError, match="phase_steps must be a positive int"):
        _seq(phase_steps=0)
    with pytest.raises(ValueError, match="fixes 'base_tasks'"):
        _seq(base_tasks=["jump"])
    with pytest.raises(ValueError, match=r"phase must be in 0\.\.3"):
        _seq().phase_tasks(4)
    env = _seq()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"Unknown split 'val'; valid splits: \['train', 'test'\]"):
        env.sample_task("val")  # as on every other suite
    assert env.sample_task("test") in env.phase_tasks()


def test_every_suite_switches_under_the_wrapper():
    for env_id in melts_envs.NON_STATIONARY_IDS:
        env = gym.make(env_id, switch_every=3)
        env.reset(seed=0)
        flags = [env.step(np.zeros(env.action_space.shape, np.float32))[4]["task_switched"] for _ in range(7)]
        assert flags == [False, False, False, True, False, False, True], env_id
        env.close()
