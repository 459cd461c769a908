"""Replay-buffer memory per transition: MeltsReplayBuffer against SB3's ReplayBuffer at equal capacity.

SB3's buffer is measured on the plain env (what SB3 SAC stores) and on the ContextObservation env (what storing
the window with every observation would cost). Writes ``benchmarks/results/memory.md``.

    python benchmarks/memory.py
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
from pathlib import Path

import gymnasium as gym
import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer

import melts_envs  # noqa: F401
from sb3_melts.common.buffers import MeltsReplayBuffer
from sb3_melts.common.wrappers import ContextObservation

RESULTS = Path(__file__).parent / "results" / "memory.md"


def sb3_nbytes(buffer: ReplayBuffer) -> int:
    arrays = [buffer.observations, buffer.actions, buffer.rewards, buffer.dones, buffer.timeouts]
    if not buffer.optimize_memory_usage:
        arrays.append(buffer.next_observations)
    return int(sum(a.nbytes for a in arrays))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--capacity", type=int, default=1_000_000)
    parser.add_argument("--context-size", type=int, default=16)
    parser.add_argument("--no-write", action="store_true")
    args = parser.parse_args()
    n_w = args.context_size
    lines = [
        "# Replay-buffer memory per transition (same run)",
        "",
        f"Command: `python benchmarks/memory.py --capacity {args.capacity} --context-size {n_w}`  ",
        f"Date: {datetime.datetime.now().isoformat(timespec='minutes')}  ",
        f"Machine: {platform.machine()}, {os.cpu_count()} CPU cores, numpy {np.__version__}  ",
        "Bytes per transition = `nbytes` of every stored array / capacity. SB3's ReplayBuffer is SB3 SAC's buffer on the "
        "plain env (float32 obs); 'SB3 on wrapped obs' is what a stacked window in every observation would cost.",
        "",
        "| env | obs / act dims | MeltsReplayBuffer (B) | SB3 ReplayBuffer (B) | ratio (target <= 1.1) "
        "| SB3 on wrapped obs (B) |",
        "| --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for env_id in ("MeltsCheetah8-v0", "MeltsPoint-v0"):
        plain = gym.make(env_id)
        wrapped = ContextObservation(plain, n_w)
        melts = MeltsReplayBuffer(args.capacity, wrapped.observation_space, plain.action_space, device="cpu", context_size=n_w)
        sb3 = ReplayBuffer(args.capacity, plain.observation_space, plain.action_space, device="cpu")
        stacked = ReplayBuffer(args.capacity, wrapped.observation_space, plain.action_space, device="cpu")
        per = [melts.nbytes() / args.capacity, sb3_nbytes(sb3) / args.capacity, sb3_nbytes(stacked) / args.capacity]
        dims = f"{plain.observation_space.shape[0]} / {plain.action_space.shape[0]}"
        lines.append(f"| {env_id} | {dims} | {per[0]:.1f} | {per[1]:.1f} | {per[0] / per[1]:.3f} | {per[2]:.0f} |")
        print(
            f"{env_id}: MeltsReplayBuffer {per[0]:.1f} B, SB3 ReplayBuffer {per[1]:.1f} B ({per[0] / per[1]:.3f}x), "
            f"SB3 on wrapped obs {per[2]:.0f} B"
        )
        del melts, sb3, stacked
    lines += [
        "",
        "MeltsReplayBuffer stores s, s', a (float32), r (float32), done and timeout (bool: 1 byte each, SB3 uses "
        "float32), the "
        "step index inside the episode (int32; it locates episode starts for the windows) and the true base-task id "
        "(int16, diagnostics only; `store_task_ids=False` drops it).",
        "",
    ]
    if not args.no_write:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text("\n".join(lines))
        print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
