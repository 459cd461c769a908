"""Checkpoint and resume: a run killed with SIGKILL mid-training goes on from its last checkpoint, losing nothing."""

from __future__ import annotations

import csv
import math
import os
import pickle
import random
import shutil
import signal
import subprocess
import sys
import time

import gymnasium as gym
import melts_envs  # noqa: F401
import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env

from sb3_melts.common.checkpoint import (
    CheckpointCallback,
    latest_checkpoint,
    load_checkpoint,
    read_meta,
    resume_checkpoint,
    rng_state,
    save_checkpoint,
)
from sb3_melts.cli.resume import read_run_config
from sb3_melts.common.state_files import load_state

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _rows(path: str) -> list[dict[str, str]]:
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


def _checkpoint_steps(run_dir: str) -> int:
    latest = latest_checkpoint(run_dir)
    return -1 if latest is None else int(read_meta(latest)["num_timesteps"])


# no wall-clock deadline of its own (a loaded machine is slow, not broken): pytest-timeout stops a stuck run, and the
# finally clause kills the training process then too
@pytest.mark.timeout(600)
def test_resume_after_sigkill(tmp_path):
    root = str(tmp_path)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    args = [
        *("--algo", "sac", "--env", "MeltsPoint-v0", "-n", "100000", "--seed", "3", "-f", root),
        *("--save-freq", "200", "--eval-freq", "200", "--num-threads", "1", "--verbose", "0"),
        *("--env-kwargs", "n_train:4", "n_test:2", "-params", "learning_starts:100", "policy_kwargs:dict(net_arch=[16])"),
    ]
    proc = subprocess.Popen([sys.executable, os.path.join(ROOT, "train.py"), *args], cwd=root, env=env, stderr=subprocess.PIPE)
    run_dir = os.path.join(root, "sac", "MeltsPoint-v0_1")
    try:
        while _checkpoint_steps(run_dir) < 400:
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            time.sleep(0.1)
    finally:
        proc.send_signal(signal.SIGKILL)  # a real kill: no cleanup, no atexit, possibly mid-write
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    steps = _checkpoint_steps(run_dir)
    saved = shutil.copytree(latest_checkpoint(run_dir), str(tmp_path / "kept_checkpoint"))
    before = [r for r in _rows(os.path.join(run_dir, "eval.csv")) if int(r["timesteps"]) <= steps]
    assert [int(r["timesteps"]) for r in before] == list(range(200, steps + 1, 200))

    total = steps + 400
    resumed = subprocess.run(
        [sys.executable, os.path.join(ROOT, "train.py"), "--resume", run_dir, "-n", str(total)],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"at {steps} steps" in resumed.stdout

    after = _rows(os.path.join(run_dir, "eval.csv"))
    timesteps = [int(r["timesteps"]) for r in after]
    assert timesteps == list(range(200, total + 1, 200))  # no gap, no duplicate
    assert after[: len(before)] == before  # rows up to the checkpoint kept verbatim
    assert len(_rows(os.path.join(run_dir, "eval_tasks.csv"))) == 6 * len(timesteps)
    evaluations = np.load(os.path.join(run_dir, "evaluations.npz"))  # truncated and continued like eval.csv
    assert list(evaluations["timesteps"]) == timesteps
    np.testing.assert_allclose(evaluations["results"].mean(axis=1), [float(r["return_mean"]) for r in after], rtol=1e-4)
    with open(os.path.join(run_dir, "0.monitor.csv")) as file:
        monitor = file.read().splitlines()
    assert monitor[1] == "r,l,t" and monitor.count("r,l,t") == 1  # the resumed leg appends its episodes
    assert len(monitor) - 2 >= total // 50 - 2  # (nearly) every 50-step episode of both legs

    model = SAC.load(os.path.join(run_dir, "MeltsPoint-v0.zip"), device="cpu")
    assert model.num_timesteps == total
    with open(os.path.join(latest_checkpoint(run_dir), "replay_buffer.pkl"), "rb") as file:
        final_buffer = pickle.load(file)
    with open(os.path.join(saved, "replay_buffer.pkl"), "rb") as file:
        old_buffer = pickle.load(file)
    assert old_buffer.pos == steps and final_buffer.pos == total
    # every transition before the checkpoint is still there, unchanged (bar the truncation mark of the last one)
    np.testing.assert_array_equal(final_buffer.observations[:steps], old_buffer.observations[:steps])
    np.testing.assert_array_equal(final_buffer.actions[:steps], old_buffer.actions[:steps])
    assert final_buffer.dones[steps - 1].all() and final_buffer.timeouts[steps - 1].all()  # the episode ended there
    assert os.path.exists(os.path.join(run_dir, "progress.1.csv"))  # the first leg's training log is kept


def _optimizer_states(model) -> dict:
    """SB3's optimizers and the task-inference learner's two (kept in its state, 'task_learner')."""
    params = model.get_parameters()
    states = {k: v for k, v in params.items() if "optimizer" in k}
    states.update({f"task_learner.{k}": v for k, v in params["task_learner"].items() if "optimizer" in k})
    return states


def test_checkpoint_round_trip_restores_rng_optimizers_and_prior(tmp_path):
    """In-process: a SACMelts-DPMM checkpoint restores weights, optimizers, prior, buffer, counters and RNGs."""
    from sb3_melts import SACMelts
    from sb3_melts.common.wrappers import ContextObservation

    def make():
        return make_vec_env(
            lambda: ContextObservation(gym.make("MeltsPoint-v0", n_train=4, n_test=2), context_size=4), n_envs=1, seed=1
        )

    model = SACMelts(
        "MlpPolicy",
        make(),
        prior="dpmm",
        context_size=4,
        latent_dim=2,
        learning_starts=100,
        train_freq=50,
        gradient_steps=5,
        task_inference_kwargs=dict(encoder_hidden_dim=16, batch_size=32, reconstruction="window"),
        prior_kwargs=dict(fit_start=100, fit_interval=50, fit_n_latents=32),
        policy_kwargs={"net_arch": [16]},
        seed=1,
        device="cpu",
    )
    model.learn(300)
    assert model.prior._fitted and model.prior.state_dict()  # the DPMM was fitted before the checkpoint
    path = save_checkpoint(model, str(tmp_path), meta={"algo": "melts_dpmm"}, extra={"hello": 1})
    expected_rng = rng_state(model)
    expected_python = random.random()
    random.setstate(expected_rng["python"])
    params = {k: v.clone() for k, v in model.policy.state_dict().items()}
    optimizers = _optimizer_states(model)
    prior_state = model.prior.state_dict()

    np.random.seed(999)
    th.manual_seed(999)
    loaded, extra = load_checkpoint(path, SACMelts, make(), device="cpu")
    assert extra == {"hello": 1}
    assert loaded.num_timesteps == 300 and loaded._n_updates == model._n_updates
    assert loaded.replay_buffer.pos == model.replay_buffer.pos == 300
    for key, value in loaded.policy.state_dict().items():
        th.testing.assert_close(value, params[key])
    loaded_optimizers = _optimizer_states(loaded)
    assert set(loaded_optimizers) == set(optimizers) and len(optimizers) >= 3
    for key, state in optimizers.items():
        for pid, slot in state["state"].items():
            th.testing.assert_close(loaded_optimizers[key]["state"][pid]["exp_avg"], slot["exp_avg"])
    assert loaded.prior.n_components == model.prior.n_components
    # the latents of the next DPMM refit come back too: a resumed run refits on the same pool, not on an empty one
    assert len(model.task_learner.latent_pool) == 32 and loaded.task_learner.last_fit == model.task_learner.last_fit
    th.testing.assert_close(loaded.task_learner.latent_pool, model.task_learner.latent_pool, rtol=0, atol=0)
    for key, value in prior_state.items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(loaded.prior.state_dict()[key], value)
    restored = rng_state(loaded)
    assert random.random() == expected_python
    assert np.array_equal(restored["numpy"][1], expected_rng["numpy"][1])
    assert th.equal(restored["torch"], expected_rng["torch"])
    assert restored["envs"] == expected_rng["envs"] and restored["action_space"] == expected_rng["action_space"]
    assert loaded._last_obs is None  # learn() starts a fresh episode
    loaded.learn(100, reset_num_timesteps=False)
    assert loaded.num_timesteps == 400


@pytest.mark.parametrize("keep", [1, 2])
def test_atomic_pointer_and_pruning(tmp_path, keep):
    model = SAC("MlpPolicy", gym.make("MeltsPoint-v0"), learning_starts=10, policy_kwargs={"net_arch": [8]}, seed=0)
    for _ in range(3):
        model.learn(20, reset_num_timesteps=False)
        save_checkpoint(model, str(tmp_path), keep=keep)
    kept = sorted(d for d in os.listdir(tmp_path / "checkpoints") if d.startswith("ckpt_"))
    assert kept == [f"ckpt_{s}" for s in (20, 40, 60)[-keep:]]
    assert latest_checkpoint(str(tmp_path)).endswith("ckpt_60")
    assert not any(d.startswith(".tmp") for d in os.listdir(tmp_path / "checkpoints"))
    # a writer killed before the rename leaves only a temporary folder: latest still points at a full checkpoint
    os.makedirs(tmp_path / "checkpoints" / ".tmp_ckpt_80_1")
    assert latest_checkpoint(str(tmp_path)).endswith("ckpt_60")


@pytest.mark.parametrize("keep", [0, -1, 1.5, True])
def test_bad_keep_is_refused_before_anything_is_written(tmp_path, keep):
    model = SAC("MlpPolicy", gym.make("MeltsPoint-v0"), learning_starts=10, policy_kwargs={"net_arch": [8]}, seed=0)
    with pytest.raises(ValueError, match=r"keep must be an int >= 1 \(complete checkpoints to keep\), got"):
        CheckpointCallback(100, str(tmp_path), keep=keep)
    with pytest.raises(ValueError, match=r"keep must be an int >= 1"):
        save_checkpoint(model, str(tmp_path), keep=keep)
    assert not os.path.exists(tmp_path / "checkpoints")


def test_resumed_sequential_stream_continues_its_phase():
    """The 4-task stream's phase follows the env's own step counter: a resumed run must not restart at phase 0."""
    from sb3_melts.cli.envs import continued_counters, make_train_env
    from sb3_melts.cli.resolve import build_experiments

    (exp,), _ = build_experiments(
        ["--algo", "sac", "--env", "MeltsCheetah4Seq-v0", "--env-kwargs", "phase_steps:100", "--n-envs", "2"]
    )
    resumed = continued_counters(exp, 500)
    assert resumed.env_kwargs == {"phase_steps": 100, "start_step": 250}  # each of the 2 envs took 250 steps
    venv = make_train_env(resumed)
    assert [e.unwrapped.phase for e in venv.envs] == [2, 2]
    (point,), _ = build_experiments(["--algo", "sac", "--env", "MeltsPoint-v0"])
    assert continued_counters(point, 500) is point  # envs without a step counter are left alone


def test_checkpoint_includes_the_gradient_steps_of_its_round(tmp_path):
    """A checkpoint is taken after its round's gradient steps (at the next round's start, and when training ends):
    the resumed run does the same gradient work as an uninterrupted one."""

    model = SAC(
        "MlpPolicy",
        "MeltsPoint-v0",
        learning_starts=50,
        train_freq=50,
        gradient_steps=3,
        batch_size=16,
        policy_kwargs={"net_arch": [8]},
        seed=0,
        device="cpu",
    )
    updates_at: dict[int, int] = {}

    class Record(CheckpointCallback):
        def _on_rollout_start(self) -> None:
            updates_at[self.model.num_timesteps] = self.model._n_updates
            super()._on_rollout_start()

    model.learn(300, callback=Record(100, str(tmp_path), keep=5))
    saved = sorted(int(d.split("_")[1]) for d in os.listdir(tmp_path / "checkpoints") if d.startswith("ckpt_"))
    assert saved == [100, 200, 300]
    for steps in saved:
        n_updates = load_state(str(tmp_path / "checkpoints" / f"ckpt_{steps}" / "state"))["n_updates"]
        # every round up to `steps` has trained: (steps - learning_starts) / train_freq rounds of 3 steps
        assert n_updates == 3 * (steps - 50) // 50, (steps, n_updates)
        assert n_updates == updates_at.get(steps, model._n_updates)


@pytest.fixture(scope="module")
def sac_checkpoints(tmp_path_factory) -> str:
    """A run folder with two checkpoints of a tiny SAC, at 20 and 40 steps (copy it before damaging it)."""
    root = str(tmp_path_factory.mktemp("sac_checkpoints"))
    model = SAC("MlpPolicy", gym.make("MeltsPoint-v0"), learning_starts=10, policy_kwargs={"net_arch": [8]}, seed=0)
    for target in (20, 40):
        model.learn(target - model.num_timesteps, reset_num_timesteps=False)
        save_checkpoint(model, root, keep=2)
    return root


def _copy(run: str, tmp_path) -> str:
    return shutil.copytree(run, str(tmp_path / "run"))


def _load_sac(path: str):
    return load_checkpoint(path, SAC, make_vec_env("MeltsPoint-v0", n_envs=1, seed=0), device="cpu")


class _Exploit:
    """Unpickling this writes a marker file: what a crafted state.pkl would do to a loader that unpickles it."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_our_state_files_are_not_pickles(tmp_path, sac_checkpoints):
    """Training state and prior live in JSON + npz; a crafted state.pkl in a checkpoint is never unpickled."""
    ckpt = tmp_path / "run" / "checkpoints" / "ckpt_20"
    _copy(sac_checkpoints, tmp_path)
    assert sorted(os.listdir(ckpt)) == ["meta.json", "model.zip", "replay_buffer.pkl", "state.json", "state.npz"]
    with np.load(ckpt / "state.npz", allow_pickle=False) as data:  # raises if an entry needed pickle
        assert all(data[key].dtype != object for key in data.files)
    marker = tmp_path / "exploited"
    with open(ckpt / "state.pkl", "wb") as file:
        pickle.dump({"rng": _Exploit(str(marker))}, file)
    model, extra = _load_sac(str(ckpt))
    assert model.num_timesteps == 20 and extra == {}
    assert not marker.exists()


def test_state_files_refuse_what_needs_pickle(tmp_path):
    from sb3_melts.common.state_files import save_state

    with pytest.raises(TypeError, match=r"state.extra.fn: a function cannot be stored without pickle"):
        save_state(str(tmp_path / "s"), {"extra": {"fn": lambda: 0}})
    with pytest.raises(TypeError, match="dict keys must be plain strings"):
        save_state(str(tmp_path / "s"), {"counts": {1: 2}})
    state = {"t": (1, "a", [2.5, None]), "big": 2**127 + 1, "inf": -math.inf, "a": np.arange(3.0), "x": th.ones(2)}
    save_state(str(tmp_path / "s"), state)
    back = load_state(str(tmp_path / "s"))
    assert back["t"] == (1, "a", [2.5, None]) and back["big"] == 2**127 + 1 and back["inf"] == -math.inf
    np.testing.assert_array_equal(back["a"], state["a"]) and th.testing.assert_close(back["x"], state["x"])
    (tmp_path / "s.npz").write_bytes(b"garbage")
    with pytest.raises(ValueError, match=r"s.npz' cannot be read"):
        load_state(str(tmp_path / "s"))


@pytest.mark.parametrize(
    ("damaged", "how"),
    [("model.zip", "truncated"), ("replay_buffer.pkl", "truncated"), ("model.zip", "garbled"), ("state.npz", "garbled")],
)
def test_damaged_latest_checkpoint_falls_back_to_the_older_one(tmp_path, sac_checkpoints, damaged, how):
    run = _copy(sac_checkpoints, tmp_path)
    path = tmp_path / "run" / "checkpoints" / "ckpt_40" / damaged
    data = path.read_bytes()
    # truncated: a full disk or a copy cut short; garbled: same size, other bytes (caught when loading)
    path.write_bytes(data[: len(data) // 2] if how == "truncated" else bytes(len(data)))
    with pytest.warns(UserWarning, match=rf"Skipped a damaged checkpoint .*{damaged}.*resuming from .*ckpt_20"):
        (model, _), used = resume_checkpoint(run, _load_sac)
    assert used.endswith("ckpt_20") and model.num_timesteps == 20


def _flip_64_bytes(path) -> None:
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(b ^ 0xFF for b in data[middle : middle + 64])
    path.write_bytes(bytes(data))


def _edit_steps(path) -> None:
    text = path.read_text()
    assert '"num_timesteps": 40' in text
    path.write_text(text.replace('"num_timesteps": 40', '"num_timesteps": 99'))  # same size


@pytest.mark.parametrize(("altered", "alter"), [("replay_buffer.pkl", _flip_64_bytes), ("state.json", _edit_steps)])
def test_an_altered_file_of_the_same_size_falls_back_to_the_older_checkpoint(tmp_path, sac_checkpoints, altered, alter):
    """Sizes alone miss flipped bytes and edited counters: meta.json's SHA-256 of every file catches them."""
    run = _copy(sac_checkpoints, tmp_path)
    path = tmp_path / "run" / "checkpoints" / "ckpt_40" / altered
    size = path.stat().st_size
    alter(path)
    assert path.stat().st_size == size
    match = (
        rf"Skipped a damaged checkpoint .*{altered} does not match the SHA-256 meta\.json recorded .*resuming from .*ckpt_20"
    )
    with pytest.warns(UserWarning, match=match):
        (model, _), used = resume_checkpoint(run, _load_sac)
    assert used.endswith("ckpt_20") and model.num_timesteps == 20


def test_a_checkpoint_without_checksums_loads_with_a_warning(tmp_path, sac_checkpoints):
    """Checkpoints written before meta.json had checksums: checked by size only, and the warning says so."""
    import json

    run = _copy(sac_checkpoints, tmp_path)
    meta_path = tmp_path / "run" / "checkpoints" / "ckpt_40" / "meta.json"
    meta = json.loads(meta_path.read_text())
    assert set(meta["sha256"]) == set(meta["files"]) == {"model.zip", "replay_buffer.pkl", "state.json", "state.npz"}
    del meta["sha256"]
    meta_path.write_text(json.dumps(meta))
    with pytest.warns(UserWarning, match=r"ckpt_40' records no checksums .*checked by size only"):
        (model, _), used = resume_checkpoint(run, _load_sac)
    assert used.endswith("ckpt_40") and model.num_timesteps == 40


def test_latest_pointing_to_a_missing_folder(tmp_path, sac_checkpoints):
    run = _copy(sac_checkpoints, tmp_path)
    root = tmp_path / "run" / "checkpoints"
    (root / "latest").write_text("ckpt_60\n")  # a folder lost after the pointer was written (a partial copy, ...)
    with pytest.warns(UserWarning, match=r"checkpoints/latest names ckpt_60, which does not exist.*resuming from .*ckpt_40"):
        (model, _), _ = resume_checkpoint(run, _load_sac)
    assert model.num_timesteps == 40
    shutil.rmtree(root / "ckpt_40")
    shutil.rmtree(root / "ckpt_20")
    with pytest.raises(ValueError, match="no intact checkpoint: checkpoints/latest names ckpt_60, which does not exist"):
        resume_checkpoint(run, _load_sac)


def test_cli_resume_falls_back_and_names_missing_checkpoints(tmp_path, capsys):
    from sb3_melts.cli.main import main

    args = [
        *("--algo", "sac", "--env", "MeltsPoint-v0", "-n", "200", "-f", str(tmp_path), "--save-freq", "100"),
        *("--eval-freq", "100", "--verbose", "0", "--env-kwargs", "n_train:2", "n_test:1"),
        *("-params", "learning_starts:50", "policy_kwargs:dict(net_arch=[8])"),
    ]
    (summary,) = main(args)
    run = summary["run_dir"]
    assert sorted(os.listdir(os.path.join(run, "checkpoints"))) == ["ckpt_100", "ckpt_200", "latest"]
    with open(os.path.join(run, "checkpoints", "ckpt_200", "model.zip"), "r+b") as file:
        file.truncate(1000)
    with pytest.warns(UserWarning, match=r"model.zip has 1000 bytes, \d+ were written \(truncated\).*ckpt_100"):
        (resumed,) = main(["--resume", run, "-n", "300"])
    assert resumed["timesteps"] == 300
    rows = _rows(os.path.join(run, "eval.csv"))
    assert [int(r["timesteps"]) for r in rows] == [100, 200, 300]  # the 200 row recomputed from the older checkpoint
    # the final model file is replaced atomically: a leg whose final save dies half-way leaves the previous one intact
    final = os.path.join(run, "MeltsPoint-v0.zip")
    before = open(final, "rb").read()
    real_save = SAC.save

    def dies_writing_the_final_zip(self, path, *args, **kwargs):  # checkpoints and best_model are saved as usual
        if "checkpoints" in str(path) or "best_model" in str(path):
            return real_save(self, path, *args, **kwargs)
        with open(path if str(path).endswith(".zip") else f"{path}.zip", "wb") as file:
            file.write(before[:100])
        raise OSError("disk full")

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(SAC, "save", dies_writing_the_final_zip)
        with pytest.raises(OSError, match="disk full"):
            main(["--resume", run, "-n", "400"])
    assert open(final, "rb").read() == before and not [f for f in os.listdir(run) if "tmp" in f]
    assert SAC.load(final, device="cpu").num_timesteps == 300
    shutil.rmtree(os.path.join(run, "checkpoints"))
    with pytest.raises(SystemExit):
        main(["--resume", run])
    assert "has no checkpoint (checkpoints/ckpt_*); was it run with --save-freq?" in capsys.readouterr().err


def test_keep_checkpoints_sets_how_many_a_run_keeps_and_may_change_on_resume(tmp_path):
    from sb3_melts.cli.main import main

    args = [
        *("--algo", "sac", "--env", "MeltsPoint-v0", "-n", "300", "-f", str(tmp_path), "--save-freq", "100"),
        *("--keep-checkpoints", "3", "--eval-freq", "-1", "--verbose", "0", "--env-kwargs", "n_train:2", "n_test:1"),
        *("-params", "learning_starts:50", "policy_kwargs:dict(net_arch=[8])"),
    ]
    (summary,) = main(args)
    run = summary["run_dir"]
    assert sorted(os.listdir(os.path.join(run, "checkpoints"))) == ["ckpt_100", "ckpt_200", "ckpt_300", "latest"]
    assert read_run_config(run).keep_checkpoints == 3  # config.yml records it, so a plain --resume keeps 3 too
    main(["--resume", run, "-n", "400", "--keep-checkpoints", "1"])
    assert sorted(os.listdir(os.path.join(run, "checkpoints"))) == ["ckpt_400", "latest"]


def test_readme_names_the_files_that_unpickle():
    """Loading SB3 zips and replay buffers runs pickled code (SB3's design): the README's Security section says so."""
    with open(os.path.join(ROOT, "README.md")) as file:
        readme = file.read()
    assert "\n## Security\n" in readme
    section = readme.split("\n## Security\n")[1].split("\n## ")[0]
    for name in ("SACMelts.load", "replay_buffer.pkl", "load_replay_buffer", "--resume", "state.npz", "allow_pickle=False"):
        assert name in section, name


def _train_py(root: str, *args: str) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [sys.executable, os.path.join(ROOT, "train.py"), *args]
    return subprocess.Popen(command, cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _episodes(path: str) -> list[int]:
    with open(path) as file:
        return [int(line.split(",")[1]) for line in file.read().splitlines()[2:]]


def test_ctrl_c_saves_the_model_and_a_checkpoint_and_resume_continues(tmp_path):
    """SIGINT mid-learn: model and checkpoint at the interrupt, one line, exit 130; --resume goes on from there."""
    root = str(tmp_path)
    args = [
        *("--algo", "sac", "--env", "MeltsPoint-v0", "-n", "100000", "--seed", "0", "-f", root, "--num-threads", "1"),
        *("--eval-freq", "-1", "--verbose", "0", "--env-kwargs", "n_train:2", "n_test:1"),
        *("-params", "learning_starts:100", "policy_kwargs:dict(net_arch=[8])"),
    ]  # no --save-freq: the interrupt writes the run's only checkpoint
    proc = _train_py(root, *args)
    run_dir = os.path.join(root, "sac", "MeltsPoint-v0_1")
    monitor = os.path.join(run_dir, "0.monitor.csv")
    deadline = time.time() + 150
    while not (os.path.exists(monitor) and len(_episodes(monitor)) >= 6):  # 300 steps in
        assert proc.poll() is None, proc.stderr.read()[-2000:]
        assert time.time() < deadline, "no 6 episodes within 150 s"
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err
    (line,) = [line for line in err.splitlines() if line.startswith("train.py:")]
    assert line.startswith("train.py: interrupted at ") and f"continue with: train.py --resume {run_dir}" in line
    steps = _checkpoint_steps(run_dir)
    assert steps >= 300 and f"interrupted at {steps} of 100000 steps" in line
    assert SAC.load(os.path.join(run_dir, "MeltsPoint-v0.zip"), device="cpu").num_timesteps == steps
    with open(os.path.join(latest_checkpoint(run_dir), "replay_buffer.pkl"), "rb") as file:
        assert pickle.load(file).pos == steps  # the buffer holds exactly the counted steps
    # an episode the interrupted leg logged after the checkpoint would be logged twice: resume trims it
    with open(monitor, "a") as file:
        file.write("-1.0,50,99.0\n")
    total = steps + 200
    resumed = subprocess.run(
        [sys.executable, os.path.join(ROOT, "train.py"), "--resume", run_dir, "-n", str(total)],
        cwd=root, capture_output=True, text=True, timeout=240, env={**os.environ, "OMP_NUM_THREADS": "1"},
    )  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"at {steps} steps" in resumed.stdout
    assert SAC.load(os.path.join(run_dir, "MeltsPoint-v0.zip"), device="cpu").num_timesteps == total
    episodes = _episodes(monitor)
    assert -1.0 not in [float(line.split(",")[0]) for line in open(monitor).read().splitlines()[2:]]
    assert sum(episodes) <= total and len(episodes) >= total // 50 - 2


def test_a_run_killed_during_its_first_checkpoint_says_so(tmp_path, capsys):
    from sb3_melts.cli.main import main

    run = tmp_path / "logs" / "sac" / "MeltsPoint-v0_1"
    (run / "MeltsPoint-v0").mkdir(parents=True)
    from sb3_melts.cli.experiment import Experiment
    import yaml

    exp = Experiment(algo="sac", env="MeltsPoint-v0", n_timesteps=100, seed=0, hyperparams={}, save_freq=50)
    (run / "MeltsPoint-v0" / "config.yml").write_text(yaml.safe_dump(exp.as_dict()))
    (run / "checkpoints" / ".tmp_ckpt_50_1234").mkdir(parents=True)  # SIGKILL before the first rename
    with pytest.raises(SystemExit) as info:
        main(["--resume", str(run)])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "was stopped while writing its first checkpoint (checkpoints/.tmp_ckpt_50_1234 is incomplete)" in err
