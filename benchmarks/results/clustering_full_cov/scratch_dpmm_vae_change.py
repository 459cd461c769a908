"""
Scratch script of the full-covariance session (2026-12-19): the DPMM-VAE (soft) on digits with one change, per seed;
prints K, the test scores and the test confusion (cluster -> classes). It runs what
``benchmarks/clustering.py --variants "dpmm-vae (soft)"`` runs, one variant at a time.

    PYTHONPATH=. python benchmarks/results/clustering_full_cov/scratch_dpmm_vae_change.py \
        '{"dpmm_kwargs": {"covariance_type": "full"}, "prior_fit_data": "posteriors"}' 0,1,2
"""

import json
import sys

import numpy as np
import torch as th

from sb3_melts.deep_clustering.datasets import load_digits_dataset
from sb3_melts.deep_clustering.experiments import DIGITS_DEFAULTS, run_method

th.set_num_threads(1)
change = json.loads(sys.argv[1])
seeds = [int(s) for s in sys.argv[2].split(",")]
data = load_digits_dataset()
for s in seeds:
    train, test = data.train_test_split(0.2, seed=s)
    r = run_method("dpmm-vae", train, test, epochs=50, seed=s, **{**DIGITS_DEFAULTS, "kl_assignment": "soft", **change})
    t = r.test_scores
    k_trace = [h["n_clusters"] for h in r.history][9::5]
    print(
        f"seed {s} {change} K {t['n_clusters']} hung {100 * t['hungarian_accuracy']:.1f} "
        f"m2o {100 * t['many_to_one_accuracy']:.1f} NMI {t['nmi']:.3f} {r.seconds:.0f}s; K per 5 epochs {k_trace}",
        flush=True,
    )
    pred = r.model.predict(test.images)
    for k in np.unique(pred):
        cnt = np.bincount(test.labels[pred == k], minlength=10)
        print(f"   cluster {k}: " + ", ".join(f"{c}:{n}" for c, n in enumerate(cnt) if n), flush=True)
