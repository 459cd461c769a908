"""
Cost per env step of the constructor defaults: ``SACMelts("MlpPolicy", env)`` against SB3's ``SAC("MlpPolicy", env)``
(each with every default), measured in the same process on the same env, as CPU time of this process per env
step once both learn (after the later of the two ``learning_starts``), so other jobs on shared cores do not count.
Also ``TQCMelts`` / ``CrossQMelts`` against sb3-contrib's ``TQC`` / ``CrossQ`` with ``--backbones``.

Usage::

    python benchmarks/defaults_cost.py                        # MeltsCheetah8-v0, 3,000 learning steps each
    python benchmarks/defaults_cost.py --env MeltsCheetahDir-v0 --steps 5000 --repeats 2
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback

import melts_envs  # noqa: F401  (registers the suites)
from sb3_melts import SACMelts


class _ClockFrom(BaseCallback):
    """Records this process's CPU time when ``num_timesteps`` reaches ``start``."""

    def __init__(self, start: int) -> None:
        super().__init__()
        self.start = start
        self.clock: float | None = None

    def _on_step(self) -> bool:
        if self.clock is None and self.num_timesteps >= self.start:
            self.clock = time.process_time()
        return True


def cost_per_step(cls: type, env_id: str, start: int, steps: int, seed: int) -> float:
    """CPU seconds per env step of ``cls("MlpPolicy", env)`` between env step ``start`` and ``start + steps``."""
    model = cls("MlpPolicy", gym.make(env_id), seed=seed, device="cpu")
    clock = _ClockFrom(start)
    model.learn(start + steps, callback=clock)
    assert clock.clock is not None
    return (time.process_time() - clock.clock) / steps


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.split("::")[0].strip(), formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--env", default="MeltsCheetah8-v0")
    parser.add_argument("--steps", type=int, default=3000, help="env steps timed, once both learn")
    parser.add_argument("--repeats", type=int, default=1, help="alternating runs of each (seeds 0, 1, ...)")
    parser.add_argument("--backbones", action="store_true", help="also TQCMelts vs TQC and CrossQMelts vs CrossQ")
    args = parser.parse_args()
    th.set_num_threads(1)
    pairs = [("SACMelts", SACMelts, "SAC", SAC)]
    if args.backbones:
        from sb3_contrib import TQC, CrossQ

        from sb3_melts import CrossQMelts, TQCMelts

        pairs += [("TQCMelts", TQCMelts, "TQC", TQC), ("CrossQMelts", CrossQMelts, "CrossQ", CrossQ)]
    lines = [
        f"- command: `python benchmarks/defaults_cost.py {' '.join(sys.argv[1:])}`",
        f"- date: {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}; machine: {os.cpu_count()} cores "
        f"({platform.machine()}), torch {th.__version__}, one torch thread, CPU time of the process",
        "",
        f"| {args.env}, every default | ms per env step (learning) | peer's | ratio |",
        "|---|---:|---:|---:|",
    ]
    for name, cls, peer_name, peer in pairs:
        start = max(cls("MlpPolicy", gym.make(args.env), device="cpu").learning_starts, 100)
        ours, theirs = [], []
        for seed in range(args.repeats):
            ours.append(cost_per_step(cls, args.env, start, args.steps, seed))
            theirs.append(cost_per_step(peer, args.env, start, args.steps, seed))
        mine, other = 1e3 * float(np.mean(ours)), 1e3 * float(np.mean(theirs))
        lines.append(f"| {name} vs {peer_name} | {mine:.1f} | {other:.1f} | **{mine / other:.2f}x** |")
        print(lines[-1], flush=True)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
