"""
Scratch script of the full-covariance session (2026-12-19): CPU seconds of one DPMM fit (cold, then a warm refit on a
new draw of the same mixture) per covariance type at N = 4096, D = 8 and 10; 8 clusters, median of 5 seeds.

    PYTHONPATH=. python benchmarks/results/clustering_full_cov/scratch_time_fit.py
"""

import time

import numpy as np
from sklearn.metrics import adjusted_rand_score

from sb3_melts.dpmm import DPMM


def data(seed: int, d: int, n: int = 4096, k: int = 8, draw: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    means, spread = rng.normal(0, 4, (k, d)), rng.uniform(0.25, 0.75, (k, d))
    rng = np.random.default_rng([seed, draw])  # a new draw of the same mixture
    y = rng.integers(0, k, n)
    return means[y] + rng.normal(0, 1, (n, d)) * spread[y], y


for d in (8, 10):
    for ct in ("diag", "full"):
        cold, warm, ks, aris = [], [], [], []
        for seed in range(5):
            X, y = data(seed, d)
            m = DPMM(covariance_type=ct, warm_start=True, random_state=seed)
            t = time.process_time()
            m.fit(X)
            cold.append(time.process_time() - t)
            ks.append(m.n_components_)
            aris.append(adjusted_rand_score(y, m.labels_))
            X2, _ = data(seed, d, draw=1)
            t = time.process_time()
            m.fit(X2)
            warm.append(time.process_time() - t)
        print(
            f"D={d} {ct}: cold {np.median(cold):.3f} s, warm refit {np.median(warm):.3f} s (CPU, median of 5); "
            f"K {ks}, ARI min {min(aris):.3f}"
        )
