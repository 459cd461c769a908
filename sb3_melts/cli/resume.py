"""``train.py --resume RUN_DIR``: the run's recorded experiment, the flags that may change, its checkpoint."""

from __future__ import annotations

import argparse
import os
import zipfile
import zlib

import numpy as np

from sb3_melts.cli.experiment import ALGO_SPECS, Experiment
from sb3_melts.cli.parser import make_parser
from sb3_melts.cli.resolve import INT_CHECKS, check_device, check_ints, check_settings
from sb3_melts.cli.run import ZOO_KEY
from sb3_melts.common import safe_yaml
from sb3_melts.cli.config import ConfigError, suggest

#: what may change between the legs of a run; everything else comes from its config.yml
RESUMABLE = (
    "n_timesteps",
    "eval_freq",
    "save_freq",
    "keep_checkpoints",
    "device",
    "num_threads",
    "verbose",
    "video",
    "log_interval",
)


def read_run_config(run_dir: str) -> Experiment:
    """The :class:`Experiment` a run directory was trained with (raises ConfigError for a foreign folder)."""
    if not os.path.isdir(run_dir):
        raise ConfigError(f"--resume {run_dir!r}: no such directory")
    candidates = [
        os.path.join(run_dir, d, "config.yml")
        for d in os.listdir(run_dir)
        if os.path.isfile(os.path.join(run_dir, d, "config.yml"))
    ]
    if not candidates:
        raise ConfigError(
            f"--resume {run_dir!r} is not a train.py run directory (no <env>/config.yml inside); "
            "give a folder like logs/<algo>/<env>_<n>"
        )
    try:
        with open(candidates[0]) as file:
            data = safe_yaml.load(file)
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"--resume {run_dir!r}: {candidates[0]} cannot be read: {err}") from None
    except safe_yaml.YAMLDataError as err:
        raise ConfigError(f"--resume {run_dir!r}: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"--resume {run_dir!r}: {candidates[0]} holds no mapping; was it written by train.py?")
    data.pop(ZOO_KEY, None)  # written for rl-zoo3's enjoy; derived from the experiment
    try:
        exp = Experiment(**data)
    except TypeError as err:
        raise ConfigError(f"--resume {run_dir!r}: {candidates[0]} was not written by this train.py ({err})") from None
    if exp.algo not in ALGO_SPECS:  # an edited config: refuse before the algorithm is looked up
        raise ConfigError(f"--resume {run_dir!r}: {candidates[0]} names {suggest(exp.algo, ALGO_SPECS, 'algo')}")
    return exp


def resumed_experiment(args: argparse.Namespace) -> Experiment:
    """
    The experiment to continue: the run's ``config.yml`` with the flags of :data:`RESUMABLE` applied.

    :raises ConfigError: for a folder that is not a resumable run, or flags that contradict it
    """
    from sb3_melts.common.checkpoint import intact_checkpoints, list_checkpoints

    refused = [
        "/".join(action.option_strings)
        for action in make_parser()._actions
        if action.dest not in (*RESUMABLE, "resume", "progress", "algo", "env", "help")
        and getattr(args, action.dest) not in (None, False)
    ]
    if refused:
        may = ", ".join(f"--{n.replace('_', '-')}" for n in RESUMABLE)
        raise ConfigError(
            f"--resume continues {args.resume!r} as recorded in its config.yml and cannot apply {', '.join(refused)}; "
            f"only {may} and --progress may change (start a new run for other settings)"
        )
    exp = read_run_config(args.resume)
    for name in RESUMABLE:
        if getattr(args, name) is not None:
            setattr(exp, name, getattr(args, name))
    exp.progress = args.progress
    check_device(exp.device)
    if exp.n_timesteps < 1:
        raise ConfigError(f"-n must be a positive number of env steps, got {exp.n_timesteps}")
    check_ints({name: getattr(exp, name) for name in INT_CHECKS})
    check_settings({name: getattr(exp, name) for name in ("num_threads", "log_interval", "verbose")})
    for name in ("algo", "env"):
        given = getattr(args, name)
        if given is not None and given != getattr(exp, name):
            raise ConfigError(f"--resume {args.resume!r} was trained with {name} {getattr(exp, name)!r}, not {given!r}")
    if not list_checkpoints(args.resume):
        root = os.path.join(args.resume, "checkpoints")
        partial = sorted(d for d in os.listdir(root) if d.startswith(".tmp_ckpt_")) if os.path.isdir(root) else []
        if partial:
            raise ConfigError(
                f"--resume {args.resume!r} was stopped while writing its first checkpoint (checkpoints/{partial[0]} "
                "is incomplete): there is nothing to resume from; start the run again"
            )
        raise ConfigError(f"--resume {args.resume!r} has no checkpoint (checkpoints/ckpt_*); was it run with --save-freq?")
    intact, problems = intact_checkpoints(args.resume)
    if not intact:
        raise ConfigError(f"--resume {args.resume!r} has no intact checkpoint: {'; '.join(problems)}")
    _check_evaluations(args.resume)
    return exp


def _check_evaluations(run_dir: str) -> None:
    """``evaluations.npz`` (which the resumed run truncates and appends to) must be readable before anything changes."""
    path = os.path.join(run_dir, "evaluations.npz")
    if not os.path.exists(path):
        return
    try:
        with np.load(path, allow_pickle=False) as data:
            for key in ("timesteps", "results", "ep_lengths"):
                data[key]
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error) as err:
        raise ConfigError(
            f"--resume {run_dir!r}: evaluations.npz cannot be read ({type(err).__name__}: {' '.join(str(err).split())}); "
            "it is damaged: move it aside to resume (eval.csv holds the same evaluations' means)"
        ) from None
