"""
What a full covariance costs the DPMM: CPU seconds of one fit per ``covariance_type``, cold and warm.

For each dimension D and covariance type this draws a mixture of well-separated Gaussians (N points, K clusters,
per-dimension spreads 0.25-0.75, means 4 apart on average), fits ``DPMM(covariance_type=..., warm_start=True,
random_state=seed)`` cold, then refits the same estimator on a new draw of the same mixture (the warm refit MELTS
makes once per epoch), and reports the median CPU seconds over the seeds, K and the worst ARI. It is a cost note
for docs/dpmm.md ("Full covariances"), not a speed target: the ratio full / diag is read within one run.

    python benchmarks/dpmm_covariance.py                        # writes benchmarks/results/dpmm_covariance.md
    python benchmarks/dpmm_covariance.py --dims 8 16 --n 8192 --out /tmp/cov.md
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import timeit  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch as th  # noqa: E402
from sklearn.metrics import adjusted_rand_score  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from sb3_melts.dpmm import DPMM  # noqa: E402
from sb3_melts.task_inference.priors import (  # noqa: E402
    full_covariance_factors,
    kl_diag_full_from_factors,
    kl_diag_full_gaussians,
    kl_diag_gaussians,
)

RESULTS = Path(__file__).resolve().parent / "results"
COVARIANCE_TYPES = ("diag", "full")


def mixture(seed: int, d: int, n: int, k: int, draw: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """:return: n points of a fixed K-cluster mixture (fixed by ``seed``) and their labels; ``draw`` redraws them"""
    rng = np.random.default_rng(seed)
    means, spread = rng.normal(0, 4, (k, d)), rng.uniform(0.25, 0.75, (k, d))
    rng = np.random.default_rng([seed, draw])
    y = rng.integers(0, k, n)
    return means[y] + rng.normal(0, 1, (n, d)) * spread[y], y


def measure(covariance_type: str, d: int, n: int, k: int, seeds: list[int]) -> dict[str, float | list[int]]:
    """:return: median cold and warm CPU seconds over ``seeds``, the K of every cold fit and the worst ARI"""
    cold, warm, ks, aris = [], [], [], []
    for seed in seeds:
        X, y = mixture(seed, d, n, k)
        model = DPMM(covariance_type=covariance_type, warm_start=True, random_state=seed)
        start = time.process_time()
        model.fit(X)
        cold.append(time.process_time() - start)
        ks.append(int(model.n_components_))
        aris.append(adjusted_rand_score(y, model.labels_))
        X_new, _ = mixture(seed, d, n, k, draw=1)
        start = time.process_time()
        model.fit(X_new)
        warm.append(time.process_time() - start)
    return {"cold": float(np.median(cold)), "warm": float(np.median(warm)), "K": ks, "ari_min": float(min(aris))}


def kl_microseconds(d: int, k: int, batch: int = 256, calls: int = 1000) -> dict[str, float]:
    """
    :return: microseconds of one prior-KL call (the task-inference step's) on a ``batch`` of posteriors against ``k``
        components: diagonal, full factored on every call, full from the factors cached once per fit
    """
    th.set_num_threads(1)
    gen = th.Generator().manual_seed(0)
    mu, logvar = th.randn(batch, d, generator=gen), 0.1 * th.randn(batch, d, generator=gen)
    means = th.randn(k, d, generator=gen, dtype=th.float64)
    root = th.randn(k, d, d, generator=gen, dtype=th.float64)
    covariances = root @ root.transpose(1, 2) + th.eye(d, dtype=th.float64)
    variances = th.diagonal(covariances, dim1=-2, dim2=-1).float()
    factors = full_covariance_factors(covariances)
    calls_of = {
        "diag": lambda: kl_diag_gaussians(mu, logvar, means.float(), variances),
        "full, factored per call": lambda: kl_diag_full_gaussians(mu, logvar, means, covariances),
        "full, cached factors": lambda: kl_diag_full_from_factors(mu, logvar, means, *factors),
    }
    return {name: min(timeit.repeat(fn, number=calls, repeat=5)) / calls * 1e6 for name, fn in calls_of.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dims", type=int, nargs="+", default=[8, 10], help="latent dimensions D (default 8 10)")
    parser.add_argument("--n", type=int, default=4096, help="points per fit (default 4096, MELTS's latent pool)")
    parser.add_argument("--k", type=int, default=8, help="clusters of the mixture (default 8)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="seeds (default 0-4)")
    parser.add_argument("--out", default=None, help="report path (default benchmarks/results/dpmm_covariance.md)")
    args = parser.parse_args(argv)
    if min(args.dims) < 1 or args.n < 2 * args.k or args.k < 1 or not args.seeds:
        parser.error("need every D >= 1, K >= 1, N >= 2K and at least one seed")

    load = os.getloadavg()
    lines = [
        "# DPMM fit cost per covariance type (`benchmarks/dpmm_covariance.py`)",
        "",
        f"* Command: `python benchmarks/dpmm_covariance.py {' '.join(sys.argv[1:] if argv is None else argv)}` "
        "(one BLAS thread)",
        f"* Date: {datetime.datetime.now().isoformat(timespec='seconds')}; machine: {platform.platform()}, "
        f"{os.cpu_count()} cores, numpy {np.__version__}; load average at start {load[0]:.1f} (CPU seconds are "
        "less sensitive to a shared machine than wall seconds)",
        f"* N = {args.n}, K = {args.k}, seeds {args.seeds}; median CPU seconds of one fit; cold = a new estimator, "
        "warm = the same estimator refitted on a new draw of the mixture",
        "",
        "| D | covariance_type | cold fit s | warm refit s | K per seed | ARI min | full / diag (cold, warm) |",
        "|---|---|---|---|---|---|---|",
    ]
    for d in args.dims:
        res = {ct: measure(ct, d, args.n, args.k, args.seeds) for ct in COVARIANCE_TYPES}
        for ct in COVARIANCE_TYPES:
            r = res[ct]
            ratio = ""
            if ct == "full":
                ratio = f"{r['cold'] / res['diag']['cold']:.2f}x, {r['warm'] / res['diag']['warm']:.2f}x"
            lines.append(f"| {d} | {ct} | {r['cold']:.3f} | {r['warm']:.3f} | {r['K']} | {r['ari_min']:.3f} | {ratio} |")
            print(lines[-1], flush=True)
    lines += ["", f"Prior KL per call (B = 256 posteriors, K = {args.k}, one torch thread; best of 5 x 1,000 calls):", ""]
    lines += ["| D | diag us | full, factored per call us | full, cached factors us |", "|---|---|---|---|"]
    for d in args.dims:
        kl = kl_microseconds(d, args.k)
        lines.append(f"| {d} | " + " | ".join(f"{v:.1f}" for v in kl.values()) + " |")
        print(lines[-1], flush=True)
    path = Path(args.out) if args.out else RESULTS / "dpmm_covariance.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
