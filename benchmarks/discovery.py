"""
Task self-discovery of finished MELTS-DPMM runs: the final model's DPMM clusters against the true base tasks.

For each ``train.py`` run folder given (or found below a folder) whose algorithm has a DPMM prior, the final model
(``<EnvId>.zip``) is loaded and scored on:

- train-task windows: one deterministic episode on every train task, 800 windows spread evenly over those episodes
  (the windows the DPMM was fitted on come from the train tasks, as in the paper's Fig. 15; a run folder keeps no
  replay buffer, so the windows come from fresh episodes of the final policy rather than from the buffer);
- test-task windows: the same on every test task (the zero-shot evaluation's latents, ``dpmm_ari`` in eval.csv).

Reported per run: the DPMM's K, the clusters holding at least 1 % of its weight, and per protocol the clusters the
points use, ARI, NMI and a linear probe: the 5-fold cross-validated accuracy of a logistic regression of the base
task from the latent means (chance = 1 / base tasks). A low ARI with a high probe accuracy is the DPMM's failure; a
probe near chance means the latents themselves do not carry the base task. Writes ``benchmarks/results/discovery.md``.

``--behaviour`` adds, per run, what the clusters hold: how the latents of the last refit (the learner's pool, saved in
the zip) spread over the clusters, and where the windows of one episode on each of the first ``--behaviour-tasks``
train tasks land when the actions are the final policy's (deterministic), uniform random, or the policy's halved;
and K of cold refits of the pool under other DPMM settings (:data:`REFIT_LEVERS`).

Usage::

    python benchmarks/discovery.py logs/bench_learning/dir
    python benchmarks/discovery.py logs/bench_learning/dir --behaviour
"""

from __future__ import annotations

import argparse
import datetime
import glob
import importlib
import os
import sys

import gymnasium as gym
import numpy as np
import torch as th
from sklearn.linear_model import LogisticRegression
from sklearn.model_selection import cross_val_score

import melts_envs  # noqa: F401  (registers the suites)
from sb3_melts.cli.envs import make_env
from sb3_melts.cli.experiment import ALGO_SPECS
from sb3_melts.cli.resume import read_run_config
from sb3_melts.cli.config import ConfigError
from sb3_melts.common.evaluation import clustering_scores, evaluate_tasks
from sb3_melts.dpmm import DPMM

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def load_run(run_dir: str, model_path: str | None = None) -> object:
    """
    :return: the final model of a run folder ``.../<algo>/<EnvId>_<n>``, or the zip at ``model_path`` (a checkpoint
        of the same run), on the CPU
    """
    run_dir = os.path.abspath(run_dir)
    env_id = os.path.basename(run_dir).rsplit("_", 1)[0]
    spec = ALGO_SPECS[os.path.basename(os.path.dirname(run_dir))]
    cls = getattr(importlib.import_module(spec.module), spec.class_name)
    return cls.load(model_path or os.path.join(run_dir, f"{env_id}.zip"), device="cpu")


def run_parser(doc: str) -> argparse.ArgumentParser:
    """:return: the argument parser of a benchmark that reads one run: ``RUN_DIR`` and ``--model`` (a checkpoint)"""
    parser = argparse.ArgumentParser(
        description=doc.split("::")[0].strip(), formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run_dir", help="a train.py run folder of a MELTS algorithm")
    parser.add_argument(
        "--model",
        default=None,
        help="a checkpoint zip of that run (default: the final model); a run keeps its newest --keep-checkpoints",
    )
    return parser


def parse_run(parser: argparse.ArgumentParser) -> tuple[argparse.Namespace, object]:
    """:return: the arguments of a :func:`run_parser` and the model they name, loaded on one torch thread"""
    args = parser.parse_args()
    th.set_num_threads(1)
    return args, load_run(args.run_dir, args.model)


def make_run_env(run_dir: str, split: str, context_size: int, probe_steps: int = 0) -> gym.Env:
    """
    The suite as the run trained (``split="train"``) or evaluated (``"test"``) on, with the ``env_kwargs`` (and
    ``eval_env_kwargs``) its ``config.yml`` records, e.g. ``reward_mode="paper"``, whose rewards the latents were
    learned from, in the context window of ``context_size`` transitions (after the ``probe_steps`` first ones of an
    exploratory prefix): ``train.py``'s own reader and env builder.
    """
    try:
        exp = read_run_config(run_dir)
    except ConfigError as err:
        raise SystemExit(f"{run_dir}: cannot rebuild the run's env ({err})") from None
    return make_env(exp, split, context_size=context_size, probe_steps=probe_steps)


def probe_accuracy(latents: np.ndarray, base_task_ids: np.ndarray, seed: int = 0) -> float:
    """:return: 5-fold cross-validated accuracy of a logistic regression of the base task from the latents"""
    if len(np.unique(base_task_ids)) < 2:
        return float("nan")
    counts = np.unique(base_task_ids, return_counts=True)[1]
    folds = int(min(5, counts.min()))  # stratified folds need every base task in each
    if folds < 2:
        return float("nan")
    probe = LogisticRegression(max_iter=2000, random_state=seed)
    return float(cross_val_score(probe, latents, base_task_ids, cv=folds).mean())


def score_run(run_dir: str, n_points: int = 800, seed: int = 0) -> dict:
    """The DPMM's K and both protocols' scores for one run folder (see the module docstring)."""
    model = load_run(run_dir)
    weights = np.asarray(model.prior.weights, dtype=np.float64)
    out = {"run": run_dir, "K": int(model.prior.n_components), "K_1pct": int(np.sum(weights >= 0.01))}
    for split in ("train", "test"):
        envs = [make_run_env(run_dir, split, model.context_size, getattr(model, "probe_steps", 0)) for _ in range(8)]
        tasks = list(envs[0].unwrapped.tasks(split))
        # with an exploratory prefix, the windows the policy acts on: those after the probe
        skip = int(getattr(model, "probe_steps", 0))
        result = evaluate_tasks(
            model, envs[0], tasks=tasks, seed=seed, latent_points=n_points, parallel_envs=envs, latent_skip=skip
        )
        clusters = result.latent_clusters
        # a run that ended before the DPMM's first fit has no clusters (eval.csv's dpmm_ari is nan then too)
        fitted = clusters is not None
        ari, nmi = clustering_scores(result.latent_base_task_ids, clusters) if fitted else (float("nan"), float("nan"))
        out[split] = {
            "n": len(result.latents),
            "K_used": len(np.unique(clusters)) if fitted else 0,
            "ari": ari,
            "nmi": nmi,
            "probe": probe_accuracy(result.latents, result.latent_base_task_ids, seed),
            "chance": 1.0 / len(np.unique(result.latent_base_task_ids)),
            "return": result.mean,
        }
    return out


def behaviour_counts(run_dir: str, n_tasks: int = 10, seed: int = 0) -> dict[str, list[int]]:
    """
    Points per DPMM cluster: the pool of the last refit, and the windows of one episode per train task (the first
    ``n_tasks``) under three behaviours (see the module docstring); windows from step ``context_size`` on.

    :param run_dir: a finished MELTS-DPMM run folder
    :param n_tasks: train tasks per behaviour
    :param seed: seed of the resets and of the random actions
    :return: cluster weights, points per cluster for ``pool`` (empty for a ``fit_recent`` run, which keeps no pool)
        and each behaviour, and K of the cold refits (:func:`refit_levers`; empty without a pool)
    """
    model = load_run(run_dir)
    dpmm = model.prior.dpmm
    k = int(dpmm.n_components_)
    pool = model.task_learner.latent_pool.cpu().numpy().astype(np.float64)
    out = {"pool": np.bincount(dpmm.predict(pool), minlength=k).tolist() if len(pool) else []}
    env = make_run_env(run_dir, "train", model.context_size, getattr(model, "probe_steps", 0))
    rng = np.random.default_rng(seed)
    for mode in ("deterministic", "random", "halved"):
        counts = np.zeros(k, dtype=np.int64)
        for i, task in enumerate(list(env.unwrapped.tasks("train"))[:n_tasks]):
            obs, _ = env.reset(seed=seed + i, options={"task": task})
            kept = []
            t = 0
            while True:
                if mode == "random":
                    action = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
                else:
                    action = model.predict(obs, deterministic=True)[0] * (0.5 if mode == "halved" else 1.0)
                obs, _, terminated, truncated, _ = env.step(action)
                t += 1
                if t >= model.context_size:
                    kept.append(obs)
                if terminated or truncated:
                    break
            if kept:
                counts += np.bincount(model.infer_task(np.stack(kept)).cluster, minlength=k)
        out[mode] = counts.tolist()
    out["weights"] = [round(float(w), 3) for w in dpmm.weights_]
    out["refits"] = refit_levers(dpmm, pool) if len(pool) else {}
    return out


#: DPMM settings tried on a run's pool, against its own warm-started fit (``--behaviour``)
REFIT_LEVERS = {
    "cold fit": {},
    "8 laps": {"n_laps": 8},
    "gamma0 = 1": {"gamma0": 1.0},
    "sF = 2": {"sF": 2.0},
    "merge_tol 1e-3": {"merge_tol": 1e-3},
    "merge_tol 1e-2": {"merge_tol": 1e-2},
}


def refit_levers(dpmm: DPMM, pool: np.ndarray) -> dict[str, int]:
    """
    :param dpmm: the run's fitted DPMM (its settings are kept except those of each lever)
    :param pool: the latents of its last refit
    :return: K of a cold fit on the pool with each of :data:`REFIT_LEVERS`
    """
    params = {**dpmm.get_params(), "warm_start": False, "random_state": 0}
    return {name: int(DPMM(**{**params, **kw}).fit(pool).n_components_) for name, kw in REFIT_LEVERS.items()}


def find_runs(paths: list[str]) -> list[str]:
    """Run folders (``.../<algo>/<EnvId>_<n>`` holding ``<EnvId>.zip``) of DPMM algorithms at or below ``paths``."""
    runs = []
    for path in paths:
        for zip_path in sorted(glob.glob(os.path.join(path, "**", "*.zip"), recursive=True)):
            run_dir = os.path.dirname(zip_path)
            env_id = os.path.basename(run_dir).rsplit("_", 1)[0]
            algo = os.path.basename(os.path.dirname(run_dir))
            spec = ALGO_SPECS.get(algo)
            if os.path.basename(zip_path) == f"{env_id}.zip" and spec is not None and spec.prior == "dpmm":
                runs.append(run_dir)
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.split("::")[0].strip(), formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("paths", nargs="+", help="run folders or folders above them")
    parser.add_argument("--points", type=int, default=800, help="windows per protocol")
    parser.add_argument("--behaviour", action="store_true", help="add what each run's clusters hold (see above)")
    parser.add_argument("--behaviour-tasks", type=int, default=10, help="train tasks per behaviour")
    parser.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "discovery.md"))
    args = parser.parse_args()
    th.set_num_threads(1)
    runs = find_runs(args.paths)
    if not runs:
        parser.error(f"no finished DPMM runs (<algo>/<EnvId>_<n>/<EnvId>.zip) under {args.paths}")
    lines = [
        "# Task self-discovery of finished MELTS-DPMM runs",
        "",
        f"- command: `python benchmarks/discovery.py {' '.join(sys.argv[1:])}`",
        f"- date: {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}; torch {th.__version__}, CPU",
        f"- {args.points} windows per protocol, spread evenly over one deterministic episode per task of the split",
        "",
        "| run | K | K (weight >= 1 %) | train windows: K used, ARI, NMI, probe | test windows: K used, ARI, NMI, probe "
        "| probe chance | test return |",
        "|---|---:|---:|---|---|---:|---:|",
    ]
    base = os.path.commonpath(runs) if len(runs) > 1 else os.path.dirname(runs[0])
    for run_dir in runs:
        s = score_run(run_dir, args.points)
        tr, te = s["train"], s["test"]
        lines.append(
            f"| {os.path.relpath(run_dir, base)} "
            f"| {s['K']} | {s['K_1pct']} | {tr['K_used']}, {tr['ari']:.2f}, {tr['nmi']:.2f}, {tr['probe']:.2f} "
            f"| {te['K_used']}, {te['ari']:.2f}, {te['nmi']:.2f}, {te['probe']:.2f} | {te['chance']:.2f} "
            f"| {te['return']:.1f} |"
        )
        print(lines[-1], flush=True)
    if args.behaviour:
        lines += [
            "",
            f"Points per cluster (cluster order = the DPMM's; episodes on the first {args.behaviour_tasks} train tasks):",
            "",
            "| run | weights | pool of the last refit | deterministic policy | random actions | actions x 0.5 "
            "| K of cold refits of the pool |",
            "|---|---|---|---|---|---|---|",
        ]
        for run_dir in runs:
            b = behaviour_counts(run_dir, args.behaviour_tasks)
            cells = [", ".join(map(str, b[key])) or "n/a" for key in ("weights", "pool", "deterministic", "random", "halved")]
            cells.append(", ".join(f"{name}: {k}" for name, k in b["refits"].items()) or "n/a")
            lines.append(f"| {os.path.relpath(run_dir, base)} | " + " | ".join(cells) + " |")
            print(lines[-1], flush=True)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as file:
        file.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"Wrote {args.out}")


if __name__ == "__main__":
    main()
