"""
MELTS on each backbone against that backbone without context, on ``MeltsPoint-v0`` at the point config's budget
(``configs/point_cpu.yml``: 20,000 steps, the same nets, batch and schedule for every algorithm), several seeds,
through ``train.py`` (the runs of ``benchmarks/learning.py``'s ``run_one``). Reports the final zero-shot test return
(mean and 95 % Student-t interval over seeds) and the wall time per run; writes ``benchmarks/results/backbones.md``.

Usage::

    python benchmarks/backbones.py                                  # TQC and CrossQ pairs, seeds 0 1 2, 2 runs at a time
    python benchmarks/backbones.py --algos melts_dpmm sac --seeds 0 # the SAC pair
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
from concurrent.futures import ThreadPoolExecutor

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from learning import ROOT, interval, run_one

PAIRS = ("melts_tqc_dpmm", "tqc", "melts_crossq_dpmm", "crossq")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("::")[0].strip())
    parser.add_argument("--algos", nargs="+", default=list(PAIRS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=None, help="override the config's budget")
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel (each uses one torch thread)")
    parser.add_argument("--log-folder", default=os.path.join(ROOT, "logs", "bench_backbones"))
    parser.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "backbones.md"))
    args = parser.parse_args()
    jobs = [(algo, seed) for seed in args.seeds for algo in args.algos]
    with ThreadPoolExecutor(args.jobs) as pool:
        results = list(pool.map(lambda job: run_one("point", job[0], job[1], args.steps, args.log_folder), jobs))
    lines = [
        "# MELTS on each backbone vs the backbone without context (MeltsPoint-v0)",
        "",
        f"Command: `python benchmarks/backbones.py --algos {' '.join(args.algos)} --seeds {' '.join(map(str, args.seeds))}`  ",
        f"Date: {datetime.datetime.now().isoformat(timespec='minutes')}  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores (shared with other jobs), {args.jobs} runs at a time  ",
        "Config: `configs/point_cpu.yml` for every algorithm (the baselines set the MELTS-only settings aside). Final "
        "zero-shot return on the 30 test tasks (mean and 95 % Student-t interval over seeds).",
        "",
        "| algorithm | zero-shot return | per seed | env steps | wall time per run |",
        "| --- | ---: | --- | ---: | ---: |",
    ]
    for algo in args.algos:
        runs = [r for r in results if r["algo"] == algo]
        finals = [float(r["rows"][-1]["return_mean"]) for r in runs]
        mean, half = interval(finals)
        steps = int(float(runs[0]["rows"][-1]["timesteps"]))
        wall = sum(r["wall_s"] for r in runs) / len(runs)
        lines.append(
            f"| {algo} | **{mean:.2f}** ± {half:.2f} | {', '.join(f'{v:.1f}' for v in finals)} | {steps} | {wall:.0f} s |"
        )
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as file:
        file.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
