"""
How much of each task's target, beyond its base task, a MELTS model's latent carries.

A base-task probe (``discovery.py``, ``latent_noise.py``) asks whether z names the base task. The oracle is told more:
the task's target too (the speed, the angle, the goal position...), and on Cheetah-8 a policy that knows only the base
task still has to find the target. For every task of the suite (train and test), one deterministic episode with the
run's policy; the posterior means of up to ``--windows`` windows after the exploratory prefix; then, within each base
task, a ridge regression of the target from z, cross-validated over tasks (5 folds, grouped by task, so a task's
windows are never both fitted and scored; the ridge penalty is chosen inside each training fold, again over tasks).
The score is R^2 = 1 - MSE / Var(target): 1 when z gives the target, 0 when it gives no more than the base task's mean
target, below 0 when the fit does worse than that mean. The table also gives each base task's mean return on those
episodes.

Usage::

    python benchmarks/latent_targets.py RUN_DIR [--model RUN_DIR/checkpoints/ckpt_200000/model.zip] [--windows 40]
"""

from __future__ import annotations

import datetime

import numpy as np
from sklearn.linear_model import Ridge
from sklearn.model_selection import GridSearchCV, GroupKFold

from discovery import make_run_env, parse_run, run_parser
from sb3_melts.common.evaluation import evaluate_tasks

SPLITS = ("train", "test")


def task_latents(model, run_dir: str, n_windows: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list]:
    """
    :return: the posterior means (N, latent_dim) of the windows, their task's index (N,), base-task id (N,) and first
        target component (N,), and per task (base-task id, return)
    """
    skip = int(getattr(model, "probe_steps", 0))
    latents, task_index, base, target, returns = [], [], [], [], []
    for split in SPLITS:
        env = make_run_env(run_dir, split, model.context_size, skip)
        for task in env.unwrapped.tasks(split):
            n = len(returns)
            result = evaluate_tasks(model, env, tasks=[task], seed=n, latent_points=n_windows, latent_skip=skip)
            latents.append(result.latents)
            task_index.append(np.full(len(result.latents), n))
            base.append(np.full(len(result.latents), int(task.base_task_id)))
            target.append(np.full(len(result.latents), float(np.ravel(task.target)[0])))
            returns.append((int(task.base_task_id), float(result.returns[0])))
    return np.concatenate(latents), np.concatenate(task_index), np.concatenate(base), np.concatenate(target), returns


def target_r2(latents: np.ndarray, task_index: np.ndarray, target: np.ndarray, folds: int = 5) -> float:
    """
    :return: the R^2 of the target from the latents: ridge regression, cross-validated over tasks, its penalty chosen
        inside each training fold, again over tasks (a penalty chosen over windows would fit each task's own windows)
    """
    if len(np.unique(task_index)) < 2 * folds or target.var() == 0:
        return float("nan")
    predicted = np.empty_like(target)
    for fit, score in GroupKFold(folds).split(latents, target, task_index):
        search = GridSearchCV(Ridge(), {"alpha": np.logspace(-3, 3, 13)}, cv=GroupKFold(folds))
        search.fit(latents[fit], target[fit], groups=task_index[fit])
        predicted[score] = search.predict(latents[score])
    return float(1.0 - ((predicted - target) ** 2).mean() / target.var())


def main() -> None:
    parser = run_parser(__doc__)
    parser.add_argument("--windows", type=int, default=40, help="windows scored per task")
    args, model = parse_run(parser)
    latents, task_index, base, target, returns = task_latents(model, args.run_dir, args.windows)
    names = make_run_env(args.run_dir, "test", model.context_size, 0).unwrapped.base_tasks
    print(f"- {args.model or args.run_dir}, {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}, CPU")
    print(f"- {len(returns)} tasks ({', '.join(SPLITS)}), {len(latents)} windows")
    print("| base task | R^2 of the target from z | target std | mean return |")
    print("|---|---:|---:|---:|")
    for b, name in enumerate(names):
        rows = base == b
        ret = np.mean([r for i, r in returns if i == b])
        r2 = target_r2(latents[rows], task_index[rows], target[rows])
        print(f"| {name} | {r2:.2f} | {target[rows].std():.2f} | {ret:.1f} |")


if __name__ == "__main__":
    main()
