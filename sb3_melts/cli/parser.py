"""The command line of ``train.py``: flags with rl-zoo3's names; every default is None so a config file can fill it."""

from __future__ import annotations

import argparse

from sb3_melts.cli.experiment import ALGOS, PRESETS, VEC_ENVS
from sb3_melts.common.checkpoint import KEEP_CHECKPOINTS


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="train.py",
        description="Train MELTS (SACMelts) and its baselines on melts_envs task suites (rl-zoo3 flag habits).",
        epilog="Defaults in [brackets]; a config file (--conf) fills what the command line leaves out. See docs/training.md.",
    )
    # every default is None here so that the YAML can fill what the command line leaves out
    parser.add_argument("--algo", type=str, default=None, help=f"algorithm, one of {', '.join(ALGOS)} [melts_dpmm]")
    parser.add_argument("--env", type=str, default=None, help="environment id, e.g. MeltsCheetah8-v0 [MeltsPoint-v0]")
    parser.add_argument("-n", "--n-timesteps", type=int, default=None, help="training env steps (overrides the config)")
    parser.add_argument("--seed", type=int, default=None, help="random seed [0]")
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="several seeds, one run each")
    parser.add_argument("-f", "--log-folder", type=str, default=None, help="log folder [logs]")
    parser.add_argument("-tb", "--tensorboard-log", type=str, default=None, help="tensorboard folder [<run dir>/tensorboard]")
    parser.add_argument("--eval-freq", type=int, default=None, help="meta-evaluate every n env steps (<= 0: only at the end)")
    parser.add_argument("--eval-episodes", type=int, default=None, help="zero-shot episodes per test task [1]")
    parser.add_argument("--few-shot", type=int, default=None, help="exploration episodes of the few-shot evaluation [0: off]")
    parser.add_argument("--save-freq", type=int, default=None, help="checkpoint every n env steps (-1: never)")
    parser.add_argument(
        "--keep-checkpoints", type=int, default=None, help=f"complete checkpoints kept, the newest [{KEEP_CHECKPOINTS}]"
    )
    parser.add_argument("--n-envs", type=int, default=None, help="number of training envs [1]")
    parser.add_argument("--vec-env", type=str, default=None, help=f"VecEnv type, one of {', '.join(VEC_ENVS)} [dummy]")
    parser.add_argument("--device", type=str, default=None, help="torch device: auto, cpu, cuda, cuda:N [auto]")
    parser.add_argument(
        "-params",
        "--hyperparams",
        type=str,
        nargs="+",
        default=None,
        metavar="KEY:VALUE",
        help="override constructor kwargs, e.g. -params learning_rate:0.001 'policy_kwargs:dict(net_arch=[64])' "
        "(values are Python literals, parsed with ast.literal_eval, never eval)",
    )
    parser.add_argument("--env-kwargs", type=str, nargs="+", default=None, metavar="KEY:VALUE", help="env kwargs")
    parser.add_argument("--eval-env-kwargs", type=str, nargs="+", default=None, metavar="KEY:VALUE", help="eval env kwargs")
    parser.add_argument("-conf", "--conf-file", "--conf", dest="conf", type=str, default=None, help="experiment YAML file")
    parser.add_argument(
        "--preset",
        type=str,
        default=None,
        help=f"SACMelts kwargs preset, one of {', '.join(PRESETS)} (cpu_sized: an alias of scaled_reference)",
    )
    parser.add_argument("-P", "--progress", action="store_true", default=False, help="progress bar (needs tqdm and rich)")
    parser.add_argument("--resume", type=str, default=None, metavar="RUN_DIR", help="continue a run from its checkpoint")
    parser.add_argument("--video", type=int, default=None, metavar="N", help="render N test episodes to mp4 after training")
    parser.add_argument("--ray", action="store_true", default=False, help="run the seeds as Ray Tune trials")
    parser.add_argument("--ray-address", type=str, default=None, help="address of a running Ray cluster (implies --ray)")
    parser.add_argument("--log-interval", type=int, default=None, help="episodes between training log dumps (-1: default)")
    parser.add_argument(
        "--num-threads",
        type=int,
        default=None,
        help="torch and numpy BLAS threads (-1: their defaults; 1 is fastest on a busy 2-core box)",
    )
    parser.add_argument("--verbose", type=int, default=None, help="verbosity, 0 or 1 [1]")
    return parser
