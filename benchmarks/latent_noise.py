"""
How much of the base task survives in the z the backbone's updates get: the posterior's mean against a sample of it.

With ``sac_context="sample"`` (the reference) the actor and critics are trained on, and the stochastic actor acts on,
a draw z ~ N(mu, sigma^2) of the posterior, not its mean. When sigma is large against the spread of the means
between base tasks, the draw hides the task from the policy even where the encoder has found it. For a MELTS model
this measures, on windows after the exploratory prefix of one deterministic episode per test task:

- the posterior's std (per dim, the root of the mean variance over windows and dims);
- the spread of the mean latents between base tasks (the std over base tasks of their mean latent, per dim, then the
  root mean square over dims) and within them (the root mean square of each base task's std);
- a linear probe of the base task (5-fold cross-validated logistic regression, as ``discovery.py``) from the means
  and from one draw per window (seeded).

A probe from draws far below the probe from means says the sampled z the policy learns on is noisier than the
task signal; a small gap says ``sac_context`` cannot matter.

Usage::

    python benchmarks/latent_noise.py RUN_DIR [--model RUN_DIR/checkpoints/ckpt_40000/model.zip] [--points 800]
"""

from __future__ import annotations

import datetime

import numpy as np

from discovery import make_run_env, parse_run, run_parser, probe_accuracy
from sb3_melts.common.evaluation import evaluate_tasks


def latent_noise(model, env, n_points: int, seed: int = 0) -> dict[str, float]:
    """The measures of the module docstring on one deterministic episode per test task of ``env``."""
    skip = int(getattr(model, "probe_steps", 0))
    result = evaluate_tasks(model, env, seed=seed, latent_points=n_points, latent_skip=skip)
    mu, var, base = result.latents, np.exp(result.latent_log_vars), result.latent_base_task_ids
    draws = mu + np.sqrt(var) * np.random.default_rng(seed).standard_normal(mu.shape)
    labels = np.unique(base)
    centres = np.stack([mu[base == b].mean(axis=0) for b in labels])
    within = np.stack([mu[base == b].std(axis=0) for b in labels])
    return {
        "n": float(len(mu)),
        "posterior_std": float(np.sqrt(var.mean())),
        "between_std": float(np.sqrt((centres.std(axis=0) ** 2).mean())),
        "within_std": float(np.sqrt((within**2).mean())),
        "probe_mean": probe_accuracy(mu, base, seed),
        "probe_draw": probe_accuracy(draws, base, seed),
        "chance": 1.0 / len(labels),
    }


def main() -> None:
    parser = run_parser(__doc__)
    parser.add_argument("--points", type=int, default=800, help="windows scored")
    args, model = parse_run(parser)
    env = make_run_env(args.run_dir, "test", model.context_size, getattr(model, "probe_steps", 0))
    m = latent_noise(model, env, args.points)
    print(f"- {args.model or args.run_dir}, {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}, CPU")
    print("| windows | posterior std | between base tasks | within base tasks | probe from means | from draws | chance |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    print(
        f"| {m['n']:.0f} | {m['posterior_std']:.3f} | {m['between_std']:.3f} | {m['within_std']:.3f} "
        f"| {m['probe_mean']:.2f} | {m['probe_draw']:.2f} | {m['chance']:.2f} |"
    )


if __name__ == "__main__":
    main()
