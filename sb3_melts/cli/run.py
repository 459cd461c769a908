"""
Running one experiment: its run directory (rl-zoo's ``<log_folder>/<algo>/<env>_<n>``), the model, the
meta-evaluation and checkpoint callbacks, ``learn``, and the files a run leaves (see ``docs/training.md``).
"""

from __future__ import annotations

import copy
import os
import shlex
import shutil
import sys
import time
from typing import Any

import torch as th
import yaml
from threadpoolctl import threadpool_limits

from sb3_melts.cli.envs import (
    baseline_probe,
    continued_counters,
    make_env,
    make_train_env,
    monitor_rows,
    trim_monitor_files,
    zoo_env_wrapper,
)
from sb3_melts.cli.experiment import Experiment, algo_class
from sb3_melts.cli.interrupt import Interrupted, StopOnInterrupt
from sb3_melts.cli.config import ConfigError


#: the key of ``config.yml`` that rl-zoo3 reads (not a field of :class:`Experiment`)
ZOO_KEY = "env_wrapper"


def next_run_dir(log_folder: str, algo: str, env_id: str) -> str:
    """``<log_folder>/<algo>/<env>_<n>`` with n one more than the largest existing (rl-zoo's run ids)."""
    folder = os.path.join(log_folder, algo)
    os.makedirs(folder, exist_ok=True)
    ids = [0]
    for name in os.listdir(folder):
        head, _, tail = name.rpartition("_")
        if head == env_id and tail.isdigit():
            ids.append(int(tail))
    run_id = max(ids) + 1
    while True:
        path = os.path.join(folder, f"{env_id}_{run_id}")
        try:
            os.makedirs(path)  # atomic: a run started beside this one may have taken the id since the listing
        except FileExistsError:
            run_id += 1
            continue
        return path


def _context_size(model: Any) -> int | None:
    size = getattr(model, "context_size", None)
    return None if size is None else int(size)


def _make_logger(run_dir: str, exp: Experiment, resumed: bool) -> Any:
    from stable_baselines3.common.logger import Logger, make_output_format

    if resumed and os.path.exists(os.path.join(run_dir, "progress.csv")):
        n = 1
        while os.path.exists(os.path.join(run_dir, f"progress.{n}.csv")):
            n += 1
        os.replace(os.path.join(run_dir, "progress.csv"), os.path.join(run_dir, f"progress.{n}.csv"))
    formats = [make_output_format("csv", run_dir)]
    if exp.verbose >= 1:
        formats.append(make_output_format("stdout", run_dir))
    try:
        import tensorboard  # noqa: F401

        tb_dir = (
            os.path.join(exp.tensorboard_log, exp.env, os.path.basename(run_dir.rstrip(os.sep)) + f"_{exp.algo}")
            if exp.tensorboard_log
            else os.path.join(run_dir, "tensorboard")
        )
        formats.append(make_output_format("tensorboard", tb_dir))
    except ImportError:
        print("tensorboard is not installed: logging to CSV only (pip install 'sb3-melts[extra]')")
    return Logger(folder=run_dir, output_formats=formats)


def _write_run_files(run_dir: str, exp: Experiment, argv: list[str] | None) -> None:
    meta_dir = os.path.join(run_dir, exp.env)
    os.makedirs(meta_dir, exist_ok=True)
    with open(os.path.join(meta_dir, "config.yml"), "w") as file:
        # env_wrapper: rl-zoo3's key, which rl_zoo3.enjoy reads from this file to rebuild the env
        yaml.safe_dump({**exp.as_dict(), ZOO_KEY: zoo_env_wrapper(exp)}, file, sort_keys=False)
    with open(os.path.join(meta_dir, "command.txt"), "w") as file:
        file.write(" ".join(shlex.quote(a) for a in ["train.py", *(sys.argv[1:] if argv is None else argv)]) + "\n")


def _learn(model: Any, exp: Experiment, steps: int, callbacks: list[Any], stopper: StopOnInterrupt, resume: bool) -> None:
    learn_kwargs: dict[str, Any] = {"progress_bar": exp.progress}
    if exp.log_interval > 0:
        learn_kwargs["log_interval"] = exp.log_interval
    with stopper.catching_sigint():
        model.learn(steps, callback=callbacks, reset_num_timesteps=not resume, **learn_kwargs)


def _save_interrupted(model: Any, exp: Experiment, run_dir: str, meta_eval: Any, envs: list[Any]) -> None:
    """After Ctrl-C: the model and a checkpoint at the interrupted step, then :class:`Interrupted` naming them."""
    from sb3_melts.common import checkpoint as ckpt

    latest = ckpt.latest_checkpoint(run_dir)  # the checkpoint callback (--save-freq) saved at the end of training
    if latest is None or int(ckpt.read_meta(latest)["num_timesteps"]) != model.num_timesteps:
        meta = {"algo": exp.algo, "env": exp.env, "seed": exp.seed}
        extra = {"meta_eval": meta_eval.state_dict(), "monitor_rows": monitor_rows(run_dir)}
        latest = ckpt.save_checkpoint(model, run_dir, meta=meta, extra=extra)
    final = ckpt.save_model(model, os.path.join(run_dir, exp.env))
    for env in envs:
        env.close()
    raise Interrupted(
        f"interrupted at {model.num_timesteps} of {exp.n_timesteps} steps: saved {final} and the checkpoint "
        f"{latest}; continue with: train.py --resume {run_dir}"
    )


def _announce_baseline_probe(exp: Experiment) -> None:
    steps, probe = baseline_probe(exp)
    if steps:
        print(f"{exp.algo} runs the config's exploratory prefix ({steps} steps of the {probe!r} probe) inside reset()")


def run_experiment(
    exp: Experiment, run_dir: str | None = None, argv: list[str] | None = None, resume: bool = False
) -> dict[str, Any]:
    """
    Train one seed (or resume it), evaluate, save and report.

    :param exp: the experiment
    :param run_dir: the run directory (default: the next ``<log_folder>/<algo>/<env>_<n>``); for ``resume`` the
        directory to continue
    :param argv: the command line, recorded in ``command.txt``
    :param resume: continue from ``run_dir``'s latest checkpoint
    :return: a summary (run_dir, timesteps, final zero-shot return, per base task, K)
    """
    from sb3_melts.common import checkpoint as ckpt
    from sb3_melts.common.callbacks import MetaEvalCallback
    from sb3_melts.common.evaluation import (
        dpmm_n_components,
        format_return_table,
        idle_returns,
        task_blind_returns,
        write_return_table,
    )
    from sb3_melts.common.state_files import load_state

    if exp.num_threads > 0:
        th.set_num_threads(exp.num_threads)
        # numpy's BLAS too (the DPMM's fits): left alone it takes every core whatever the run asked for
        threadpool_limits(exp.num_threads, user_api="blas")
    cls = algo_class(exp.algo)
    extra: dict[str, Any] = {}
    if resume:
        assert run_dir is not None

        def load(checkpoint: str) -> tuple[Any, dict[str, Any], Any]:
            steps = int(ckpt.read_meta(checkpoint)["num_timesteps"])
            rows = load_state(os.path.join(checkpoint, "state"))["extra"].get("monitor_rows")
            trim_monitor_files(run_dir, steps // exp.n_envs, rows)  # episodes the killed leg logged after it
            env = make_train_env(continued_counters(exp, steps), monitor_dir=run_dir, append=True)
            try:
                return (*ckpt.load_checkpoint(checkpoint, cls, env, device=exp.device), env)
            except BaseException:
                env.close()
                raise

        try:
            (model, extra, env), latest = ckpt.resume_checkpoint(run_dir, load)
        except ValueError as err:
            raise ConfigError(f"--resume: {err}") from None
        print(f"Resuming {run_dir} from {latest} at {model.num_timesteps} steps")
    else:
        created = run_dir is None
        if run_dir is None:
            run_dir = next_run_dir(exp.log_folder, exp.algo, exp.env)
        else:
            os.makedirs(run_dir, exist_ok=True)
        kwargs = copy.deepcopy(exp.hyperparams)  # SB3 writes into policy_kwargs
        policy = kwargs.pop("policy", "MlpPolicy")
        try:
            env = make_train_env(exp, monitor_dir=run_dir)
            model = cls(policy, env, seed=exp.seed, device=exp.device, verbose=exp.verbose, **kwargs)
        except BaseException:
            if created:  # build_experiments checked every value; still, a model that cannot be built leaves no folder
                shutil.rmtree(run_dir, ignore_errors=True)
            raise
        _write_run_files(run_dir, exp, argv)
    print(f"Run directory: {run_dir}")
    _announce_baseline_probe(exp)
    model.set_logger(_make_logger(run_dir, exp, resumed=resume))

    context_size = _context_size(model) if exp.spec.is_melts else None
    probe_steps = int(getattr(model, "probe_steps", 0)) if exp.spec.is_melts else 0
    eval_env = make_env(exp, split="test", context_size=context_size, probe_steps=probe_steps)
    latent_skip = exp.latent_skip if exp.latent_skip >= 0 else (context_size or 0) + probe_steps
    meta_eval = MetaEvalCallback(
        eval_env,
        eval_freq=exp.eval_freq,
        log_path=run_dir,
        n_eval_episodes=exp.eval_episodes,
        few_shot=exp.few_shot,
        seed=exp.seed + 12345,
        latent_points=exp.latent_points,
        latent_skip=latent_skip,
        verbose=exp.verbose,
    )
    # first in the list: its end-of-training step runs before the checkpoint callback's
    stopper = StopOnInterrupt(on_stop=lambda: setattr(meta_eval, "eval_at_end", False))
    callbacks: list[Any] = [stopper, meta_eval]
    if resume:
        meta_eval.load_state_dict(extra["meta_eval"])
        meta_eval.truncate_after(model.num_timesteps)
    if exp.save_freq > 0:
        callbacks.append(
            ckpt.CheckpointCallback(
                exp.save_freq,
                run_dir,
                meta={"algo": exp.algo, "env": exp.env, "seed": exp.seed},
                extra_state=lambda: {"meta_eval": meta_eval.state_dict(), "monitor_rows": monitor_rows(run_dir)},
                keep=exp.keep_checkpoints,
                verbose=exp.verbose,
            )
        )
    remaining = exp.n_timesteps - model.num_timesteps
    start = time.time()
    if remaining > 0:
        _learn(model, exp, remaining, callbacks, stopper, resume)
        if stopper.interrupted:
            _save_interrupted(model, exp, run_dir, meta_eval, [env, eval_env])
    elif meta_eval.last_result is None:
        meta_eval.init_callback(model)
        meta_eval.evaluate()
    train_time = time.time() - start
    ckpt.save_model(model, os.path.join(run_dir, exp.env))
    result = meta_eval.last_result
    assert result is not None
    title = (
        f"Zero-shot return on the {len(result.tasks)} test tasks of {exp.env} "
        f"({exp.algo}, seed {exp.seed}, {model.num_timesteps} steps)"
    )
    # what the returns mean: the zero action on the same tasks and seeds, and the best task-blind return if known
    idle = idle_returns(eval_env, result.tasks, seed=meta_eval.seed)
    task_blind = task_blind_returns(eval_env, result.tasks)
    write_return_table(result, run_dir, title=title, idle=idle, task_blind=task_blind)
    print(format_return_table(result, title, idle, task_blind))
    if exp.video > 0:
        from sb3_melts.common.video import record_videos

        paths = record_videos(
            model,
            lambda: make_env(exp, "test", "rgb_array", context_size, probe_steps),
            result.tasks,
            exp.video,
            os.path.join(run_dir, "videos"),
        )
        print(f"Videos: {', '.join(paths)}")
    env.close()
    eval_env.close()
    k = dpmm_n_components(model)
    return {
        "run_dir": run_dir,
        "algo": exp.algo,
        "env": exp.env,
        "seed": exp.seed,
        "timesteps": int(model.num_timesteps),
        "train_time_s": train_time,
        "zero_shot_return": result.mean,
        "per_base_task": result.per_base_task(),
        "n_components": k,
    }
