"""
Train MELTS and its baselines on the ``melts_envs`` suites, with rl-zoo3's flag habits.

::

    python train.py --algo melts_dpmm --env MeltsCheetah8-v0 -n 200000 --seed 0
    python train.py --conf configs/cheetah8_dpmm.yml --seeds 0 1 2
    python train.py --resume logs/melts_dpmm/MeltsCheetah8-v0_1

Algorithms (``--algo``): ``melts_dpmm`` (SACMelts with the DPMM prior), ``melts_gauss`` (SACMelts with the
N(0, I) prior), ``sac`` (SB3 SAC without context), ``sac_oracle`` (SB3 SAC with the true task in the
observation). Runs land in ``<log-folder>/<algo>/<env>_<n>/`` (see ``docs/training.md`` for the files).
"""

from __future__ import annotations

import argparse
import copy
import difflib
import math
import os
import shlex
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
import yaml

from sb3_melts.common.config import (
    ConfigError,
    check_type,
    constructor_parameters,
    load_yaml,
    parse_key_values,
    parse_value,
    suggest,
)

ALGOS = ("melts_dpmm", "melts_gauss", "sac", "sac_oracle")
PRESETS = ("none", "reference", "cpu_sized")
VEC_ENVS = ("dummy", "subproc")

# keys an experiment YAML may hold at top level (besides these, everything is an error with a suggestion)
CONFIG_KEYS = {
    "algo": str,
    "env": str,
    "n_timesteps": int,
    "seed": int,
    "seeds": list,
    "eval_freq": int,
    "eval_episodes": int,
    "few_shot": int,
    "save_freq": int,
    "n_envs": int,
    "vec_env": str,
    "device": str,
    "preset": str,
    "hyperparams": dict,
    "env_kwargs": dict,
    "eval_env_kwargs": dict,
    "log_folder": str,
    "tensorboard_log": str,
    "video": int,
    "latent_points": int,
    "latent_skip": int,
    "log_interval": int,
    "num_threads": int,
    "verbose": int,
    "description": str,
}


@dataclass
class Experiment:
    """A fully resolved training run (what ``config.yml`` records)."""

    algo: str
    env: str
    n_timesteps: int
    seed: int
    hyperparams: dict[str, Any]
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_env_kwargs: dict[str, Any] = field(default_factory=dict)
    eval_freq: int = 10_000
    eval_episodes: int = 1
    few_shot: int = 0
    save_freq: int = -1
    n_envs: int = 1
    vec_env: str = "dummy"
    device: str = "auto"
    preset: str = "none"
    log_folder: str = "logs"
    tensorboard_log: str = ""
    video: int = 0
    latent_points: int = 800
    latent_skip: int = -1
    log_interval: int = -1
    num_threads: int = -1
    verbose: int = 1
    progress: bool = False
    ignored: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        out = {k: copy.deepcopy(v) for k, v in self.__dict__.items()}
        return _plain(out)


def _plain(value: Any) -> Any:
    """YAML-safe copy (tuples -> lists, numpy scalars -> python)."""
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


# -- the command line ---------------------------------------------------------------------------------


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
    parser.add_argument("--preset", type=str, default=None, help=f"SACMelts kwargs preset, one of {', '.join(PRESETS)}")
    parser.add_argument("-P", "--progress", action="store_true", default=False, help="progress bar (needs tqdm and rich)")
    parser.add_argument("--resume", type=str, default=None, metavar="RUN_DIR", help="continue a run from its checkpoint")
    parser.add_argument("--video", type=int, default=None, metavar="N", help="render N test episodes to mp4 after training")
    parser.add_argument("--ray", action="store_true", default=False, help="run the seeds as Ray Tune trials")
    parser.add_argument("--ray-address", type=str, default=None, help="address of a running Ray cluster (implies --ray)")
    parser.add_argument("--log-interval", type=int, default=None, help="episodes between training log dumps (-1: default)")
    parser.add_argument(
        "--num-threads", type=int, default=None, help="torch threads (-1: torch's default; 1 is fastest on a busy 2-core box)"
    )
    parser.add_argument("--verbose", type=int, default=None, help="verbosity, 0 or 1 [1]")
    return parser


def _check_env_id(env_id: str) -> str:
    import melts_envs  # noqa: F401  (registers the ids)

    bare = env_id.split(":", 1)[1] if env_id.startswith("melts_envs:") else env_id
    if bare not in gym.registry:
        melts_ids = [k for k in gym.registry if k.startswith("Melts")]
        close = difflib.get_close_matches(bare, list(gym.registry), n=3, cutoff=0.6)
        hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        raise ConfigError(f"Unknown env id {env_id!r}.{hint} melts_envs ids: {', '.join(melts_ids)}")
    return bare


def _check_device(device: str) -> str:
    try:
        parsed = th.device(device) if device != "auto" else None
    except (RuntimeError, TypeError):
        raise ConfigError(f"Unknown device {device!r}; use auto, cpu, cuda or cuda:N") from None
    if parsed is not None and parsed.type == "cuda" and not th.cuda.is_available():
        raise ConfigError(f"Device {device!r} requested but CUDA is not available here; use --device cpu or auto")
    return device


def algo_class(algo: str) -> type:
    """The model class behind an ``--algo`` name (imported lazily: SACMelts pulls in the task-inference code)."""
    if algo in ("sac", "sac_oracle"):
        from stable_baselines3 import SAC

        return SAC
    try:
        from sb3_melts import SACMelts  # type: ignore[attr-defined]
    except ImportError as err:
        raise ConfigError(f"--algo {algo} needs sb3_melts.SACMelts, which cannot be imported here: {err}") from None
    return SACMelts


def _preset(name: str) -> dict[str, Any]:
    if name == "none":
        return {}
    try:
        from sb3_melts.melts import presets  # type: ignore[attr-defined]
    except ImportError as err:
        raise ConfigError(f"--preset {name} needs sb3_melts.melts.presets, which cannot be imported: {err}") from None
    return copy.deepcopy(getattr(presets, name.upper()))


def resolve_hyperparams(algo: str, preset: str, hyperparams: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """
    Merge the preset with the given kwargs and check every name and type against the algorithm's constructor.

    For the SB3 baselines, SACMelts-only kwargs (a preset's context_size, prior, ...) are set aside so that one
    config serves all four algorithms with the same SAC settings; they are returned as ``ignored``.

    :return: (the constructor kwargs, the ignored ones)
    """
    merged = {**_preset(preset), **hyperparams}
    if algo in ("melts_dpmm", "melts_gauss") and "prior" in merged:
        wanted = "dpmm" if algo == "melts_dpmm" else "gauss"
        if merged["prior"] != wanted:
            raise ConfigError(
                f"--algo {algo} sets prior={wanted!r}; the hyperparameter prior={merged['prior']!r} contradicts it"
            )
    cls = algo_class(algo)
    params = constructor_parameters(cls)
    ignored: dict[str, Any] = {}
    melts_params: dict[str, Any] = {}
    if algo in ("sac", "sac_oracle"):
        try:
            melts_params = constructor_parameters(algo_class("melts_gauss"))
        except ConfigError:
            melts_params = {}
    out: dict[str, Any] = {}
    for key, value in merged.items():
        if key in ("policy", "n_timesteps"):
            out[key] = value
            continue
        if key not in params:
            if key in melts_params or key in ("prior", "kl_assignment", "context_size", "latent_dim"):
                ignored[key] = value
                continue
            raise ConfigError(suggest(key, params, f"hyperparameter for {algo} ({cls.__name__})"))
        if key in ("seed", "device", "env", "verbose", "tensorboard_log"):
            raise ConfigError(f"Set {key!r} with its own flag (--{key.replace('_', '-')}), not as a hyperparameter")
        if key == "policy_kwargs" and isinstance(value, str):
            value = parse_value(value)
        out[key] = check_type(key, value, params[key].annotation, "hyperparams")
    if algo in ("sac", "sac_oracle") and isinstance(out.get("policy_kwargs"), dict):
        from stable_baselines3.sac.policies import SACPolicy

        policy_params = constructor_parameters(SACPolicy)
        kept, dropped = {}, {}
        for key, value in out["policy_kwargs"].items():
            (kept if key in policy_params else dropped)[key] = value
        out["policy_kwargs"] = kept
        if dropped:
            ignored["policy_kwargs"] = dropped
    if algo in ("melts_dpmm", "melts_gauss"):
        out["prior"] = "dpmm" if algo == "melts_dpmm" else "gauss"
    return out, ignored


def _read_config(path: str | None) -> dict[str, Any]:
    """The experiment YAML with every top-level key and type checked."""
    conf: dict[str, Any] = load_yaml(path) if path else {}
    for key in conf:
        if key not in CONFIG_KEYS:
            raise ConfigError(suggest(key, CONFIG_KEYS, f"key in config file {path!r}"))
        if conf[key] is not None and not isinstance(conf[key], CONFIG_KEYS[key]):
            if not (CONFIG_KEYS[key] is int and isinstance(conf[key], float) and float(conf[key]).is_integer()):
                raise ConfigError(f"Config key {key!r} in {path!r} must be {CONFIG_KEYS[key].__name__}, got {conf[key]!r}")
            conf[key] = int(conf[key])
    return conf


def _check_ints(ints: dict[str, int]) -> None:
    for name, minimum in (("eval_episodes", 1), ("few_shot", 0), ("n_envs", 1), ("video", 0), ("latent_points", 0)):
        if ints[name] < minimum:
            raise ConfigError(f"--{name.replace('_', '-')} must be >= {minimum}, got {ints[name]}")
    if ints["save_freq"] == 0:
        raise ConfigError("--save-freq must be a positive number of env steps, or -1 for no checkpoints")


def _check_progress() -> None:
    try:
        import rich  # noqa: F401
        import tqdm  # noqa: F401
    except ImportError:
        raise ConfigError("--progress needs tqdm and rich: pip install 'sb3-melts[extra]'") from None


def _seeds(args: argparse.Namespace, conf: dict[str, Any]) -> list[int]:
    seeds = args.seeds if args.seeds is not None else conf.get("seeds")
    if seeds is None:
        return [args.seed if args.seed is not None else int(conf.get("seed") or 0)]
    if args.seed is not None:
        raise ConfigError("Give either --seed or --seeds, not both")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"--seeds has duplicates: {seeds}")
    return list(seeds)


def build_experiments(argv: list[str] | None = None) -> tuple[list[Experiment], argparse.Namespace]:
    """
    Parse and check the command line and the config file; nothing is trained or written.

    :param argv: the arguments (default: ``sys.argv[1:]``)
    :return: one :class:`Experiment` per seed and the parsed namespace
    :raises ConfigError: on any bad input, with a message naming the problem and the valid choices
    """
    parser = make_parser()
    args = parser.parse_args(argv)
    if args.resume is not None:
        return [], args
    conf = _read_config(args.conf)

    def pick(name: str, default: Any) -> Any:
        value = getattr(args, name, None)
        if value is not None:
            return value
        value = conf.get(name)
        return default if value is None else value

    algo = pick("algo", "melts_dpmm")
    if algo not in ALGOS:
        raise ConfigError(suggest(algo, ALGOS, "algo"))
    env_id = _check_env_id(pick("env", "MeltsPoint-v0"))
    vec_env = pick("vec_env", "dummy")
    if vec_env not in VEC_ENVS:
        raise ConfigError(suggest(vec_env, VEC_ENVS, "--vec-env"))
    preset = pick("preset", "none")
    if preset not in PRESETS:
        raise ConfigError(suggest(preset, PRESETS, "preset"))
    device = _check_device(pick("device", "auto"))
    n_timesteps = pick("n_timesteps", None)
    hyper = dict(conf.get("hyperparams") or {})
    hyper.update(parse_key_values(args.hyperparams, "-params"))
    if n_timesteps is None:
        n_timesteps = hyper.get("n_timesteps", 10_000)
    hyper.pop("n_timesteps", None)
    if not isinstance(n_timesteps, (int, float)) or isinstance(n_timesteps, bool) or n_timesteps < 1:
        raise ConfigError(f"n_timesteps must be a positive integer, got {n_timesteps!r}")
    hyperparams, ignored = resolve_hyperparams(algo, preset, hyper)
    env_kwargs = {**(conf.get("env_kwargs") or {}), **parse_key_values(args.env_kwargs, "--env-kwargs")}
    eval_env_kwargs = {**(conf.get("eval_env_kwargs") or {}), **parse_key_values(args.eval_env_kwargs, "--eval-env-kwargs")}
    if "split" in env_kwargs:
        raise ConfigError("env_kwargs must not set 'split': training uses the train split, evaluation the test split")

    ints = {
        "eval_freq": pick("eval_freq", 10_000),
        "eval_episodes": pick("eval_episodes", 1),
        "few_shot": pick("few_shot", 0),
        "save_freq": pick("save_freq", -1),
        "n_envs": pick("n_envs", 1),
        "video": pick("video", 0),
        "latent_points": pick("latent_points", 800),
        "latent_skip": pick("latent_skip", -1),
        "log_interval": pick("log_interval", -1),
        "num_threads": pick("num_threads", -1),
        "verbose": pick("verbose", 1),
    }
    _check_ints(ints)
    if args.progress:
        _check_progress()
    seeds = _seeds(args, conf)
    if args.ray_address:
        args.ray = True
    if ints["video"] > 0:
        _check_video(env_id, env_kwargs)

    experiments = [
        Experiment(
            algo=algo,
            env=env_id,
            n_timesteps=int(n_timesteps),
            seed=int(seed),
            hyperparams=copy.deepcopy(hyperparams),
            env_kwargs=env_kwargs,
            eval_env_kwargs=eval_env_kwargs,
            vec_env=vec_env,
            device=device,
            preset=preset,
            log_folder=pick("log_folder", "logs"),
            tensorboard_log=pick("tensorboard_log", ""),
            progress=args.progress,
            ignored=ignored,
            **ints,
        )
        for seed in seeds
    ]
    # build the envs once now so that bad env kwargs fail before any training starts
    _probe_env(experiments[0])
    return experiments, args


def _probe_env(exp: Experiment) -> None:
    try:
        env = gym.make(f"melts_envs:{exp.env}", **exp.env_kwargs)
        test = gym.make(f"melts_envs:{exp.env}", split="test", **{**exp.env_kwargs, **exp.eval_env_kwargs})
    except (TypeError, ValueError, IndexError, KeyError) as err:
        raise ConfigError(f"Bad env kwargs for {exp.env} {exp.env_kwargs}: {type(err).__name__}: {err}") from None
    for e in (env, test):
        if not hasattr(e.unwrapped, "tasks"):
            raise ConfigError(f"{exp.env} is not a task suite (no tasks(split)); use a melts_envs id")
    if not test.unwrapped.tasks("test"):
        raise ConfigError(f"{exp.env} has no test tasks with these env kwargs; evaluation needs the test split")
    env.close()
    test.close()


def _check_video(env_id: str, env_kwargs: dict[str, Any]) -> None:
    try:
        import imageio  # noqa: F401
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise ConfigError("--video needs imageio and imageio-ffmpeg: pip install 'sb3-melts[plots]'") from None
    spec = gym.spec(env_id)
    env = gym.make(f"melts_envs:{env_id}", render_mode="rgb_array", **env_kwargs)
    modes = env.metadata.get("render_modes", [])
    env.close()
    if "rgb_array" not in modes:
        raise ConfigError(f"--video needs render_mode='rgb_array', which {spec.id} does not support (modes: {modes})")


# -- building and running one experiment ----------------------------------------------------------------


def next_run_dir(log_folder: str, algo: str, env_id: str) -> str:
    """``<log_folder>/<algo>/<env>_<n>`` with n one more than the largest existing (rl-zoo's run ids)."""
    folder = os.path.join(log_folder, algo)
    os.makedirs(folder, exist_ok=True)
    ids = [0]
    for name in os.listdir(folder):
        head, _, tail = name.rpartition("_")
        if head == env_id and tail.isdigit():
            ids.append(int(tail))
    path = os.path.join(folder, f"{env_id}_{max(ids) + 1}")
    os.makedirs(path)  # fails if a parallel run took the same id, instead of sharing a folder
    return path


def melts_context_size(exp: Experiment) -> int | None:
    """The context window of a SACMelts experiment (its kwarg or the constructor's default); None for SAC."""
    if exp.algo not in ("melts_dpmm", "melts_gauss"):
        return None
    if "context_size" in exp.hyperparams:
        return int(exp.hyperparams["context_size"])
    return int(constructor_parameters(algo_class(exp.algo))["context_size"].default)


def make_env(
    exp: Experiment, split: str = "train", render_mode: str | None = None, context_size: int | None = None
) -> gym.Env:
    """
    One env of the experiment, wrapped as the algorithm needs it: the oracle's task features for ``sac_oracle``,
    the context window (``ContextObservation``) for SACMelts when ``context_size`` is given.
    """
    kwargs = dict(exp.env_kwargs)
    if split == "test":
        kwargs = {**kwargs, **exp.eval_env_kwargs, "split": "test"}
    env = gym.make(f"melts_envs:{exp.env}", render_mode=render_mode, **kwargs)
    if exp.algo == "sac_oracle":
        from sb3_melts.common.oracle import TaskInObservation

        env = TaskInObservation(env)
    if context_size is not None:
        from sb3_melts.common.wrappers import ContextObservation

        env = ContextObservation(env, context_size=context_size)
    return env


def make_train_env(exp: Experiment) -> Any:
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    return make_vec_env(
        _EnvFactory(exp),
        n_envs=exp.n_envs,
        seed=exp.seed,
        vec_env_cls=SubprocVecEnv if exp.vec_env == "subproc" else DummyVecEnv,
    )


class _EnvFactory:
    """Picklable env constructor (SubprocVecEnv sends it to its workers)."""

    def __init__(self, exp: Experiment) -> None:
        self.exp = exp

    def __call__(self) -> gym.Env:
        return make_env(self.exp, context_size=melts_context_size(self.exp))


def _context_size(model: Any) -> int | None:
    size = getattr(model, "context_size", None)
    return None if size is None else int(size)


def _make_logger(run_dir: str, exp: Experiment, resumed: bool) -> Any:
    from stable_baselines3.common.logger import Logger, make_output_format

    if resumed and os.path.exists(os.path.join(run_dir, "progress.csv")):
        n = 1
        while os.path.exists(os.path.join(run_dir, f"progress.{n}.csv")):
            n += 1
        os.replace(os.path.join(run_dir, "progress.csv"), os.path.join(run_dir, f"progress.{n}.csv"))
    formats = [make_output_format("csv", run_dir)]
    if exp.verbose >= 1:
        formats.append(make_output_format("stdout", run_dir))
    try:
        import tensorboard  # noqa: F401

        tb_dir = (
            os.path.join(exp.tensorboard_log, exp.env, os.path.basename(run_dir.rstrip(os.sep)) + f"_{exp.algo}")
            if exp.tensorboard_log
            else os.path.join(run_dir, "tensorboard")
        )
        formats.append(make_output_format("tensorboard", tb_dir))
    except ImportError:
        print("tensorboard is not installed: logging to CSV only (pip install 'sb3-melts[extra]')")
    return Logger(folder=run_dir, output_formats=formats)


def _write_run_files(run_dir: str, exp: Experiment, argv: list[str] | None) -> None:
    meta_dir = os.path.join(run_dir, exp.env)
    os.makedirs(meta_dir, exist_ok=True)
    with open(os.path.join(meta_dir, "config.yml"), "w") as file:
        yaml.safe_dump(exp.as_dict(), file, sort_keys=False)
    with open(os.path.join(meta_dir, "command.txt"), "w") as file:
        file.write(" ".join(shlex.quote(a) for a in ["train.py", *(sys.argv[1:] if argv is None else argv)]) + "\n")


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
    with open(candidates[0]) as file:
        data = yaml.safe_load(file)
    try:
        return Experiment(**data)
    except TypeError as err:
        raise ConfigError(f"--resume {run_dir!r}: {candidates[0]} was not written by this train.py ({err})") from None


def _continued_counters(exp: Experiment, num_timesteps: int) -> Experiment:
    """
    For envs driven by their own step counter (``start_step`` kwarg: the sequential stream's phases), start the
    resumed envs where the killed ones were: each of the ``n_envs`` envs took ``num_timesteps / n_envs`` steps.
    """
    import inspect

    from gymnasium.envs.registration import load_env_creator

    import melts_envs  # noqa: F401  (registers the ids)

    spec = gym.spec(exp.env)
    creator = load_env_creator(spec.entry_point) if isinstance(spec.entry_point, str) else spec.entry_point
    if "start_step" not in inspect.signature(creator).parameters:
        return exp
    resumed = copy.deepcopy(exp)
    start = int(exp.env_kwargs.get("start_step", spec.kwargs.get("start_step", 0)))
    resumed.env_kwargs = {**exp.env_kwargs, "start_step": start + num_timesteps // exp.n_envs}
    return resumed


def run_experiment(
    exp: Experiment, run_dir: str | None = None, argv: list[str] | None = None, resume: bool = False
) -> dict[str, Any]:
    """
    Train one seed (or resume it), evaluate, save and report.

    :param exp: the experiment
    :param run_dir: the run directory (default: the next ``<log_folder>/<algo>/<env>_<n>``); for ``resume`` the
        directory to continue
    :param argv: the command line, recorded in ``command.txt``
    :param resume: continue from ``run_dir``'s latest checkpoint
    :return: a summary (run_dir, timesteps, final zero-shot return, per base task, K)
    """
    from sb3_melts.common import checkpoint as ckpt
    from sb3_melts.common.callbacks import MetaEvalCallback, dpmm_n_components, format_return_table, write_return_table

    if exp.num_threads > 0:
        th.set_num_threads(exp.num_threads)
    cls = algo_class(exp.algo)
    extra: dict[str, Any] = {}
    if resume:
        assert run_dir is not None
        latest = ckpt.latest_checkpoint(run_dir)
        if latest is None:
            raise ConfigError(
                f"--resume {run_dir!r} has no complete checkpoint (checkpoints/latest); was it run with --save-freq?"
            )
        env = make_train_env(_continued_counters(exp, int(ckpt.read_meta(latest)["num_timesteps"])))
        model, extra = ckpt.load_checkpoint(latest, cls, env, device=exp.device)
        print(f"Resuming {run_dir} from {latest} at {model.num_timesteps} steps")
    else:
        env = make_train_env(exp)
        if run_dir is None:
            run_dir = next_run_dir(exp.log_folder, exp.algo, exp.env)
        else:
            os.makedirs(run_dir, exist_ok=True)
        _write_run_files(run_dir, exp, argv)
        kwargs = dict(exp.hyperparams)
        policy = kwargs.pop("policy", "MlpPolicy")
        model = cls(policy, env, seed=exp.seed, device=exp.device, verbose=exp.verbose, **kwargs)
    print(f"Run directory: {run_dir}")
    model.set_logger(_make_logger(run_dir, exp, resumed=resume))

    context_size = _context_size(model) if exp.algo in ("melts_dpmm", "melts_gauss") else None
    eval_env = make_env(exp, split="test", context_size=context_size)
    latent_skip = exp.latent_skip if exp.latent_skip >= 0 else (context_size or 0)
    meta_eval = MetaEvalCallback(
        eval_env,
        eval_freq=exp.eval_freq,
        log_path=run_dir,
        n_eval_episodes=exp.eval_episodes,
        few_shot=exp.few_shot,
        seed=exp.seed + 12345,
        latent_points=exp.latent_points,
        latent_skip=latent_skip,
        verbose=exp.verbose,
    )
    callbacks: list[Any] = [meta_eval]
    if resume:
        meta_eval.load_state_dict(extra["meta_eval"])
        meta_eval.truncate_after(model.num_timesteps)
    if exp.save_freq > 0:
        callbacks.append(
            ckpt.CheckpointCallback(
                exp.save_freq,
                run_dir,
                meta={"algo": exp.algo, "env": exp.env, "seed": exp.seed},
                extra_state=lambda: {"meta_eval": meta_eval.state_dict()},
                verbose=exp.verbose,
            )
        )
    remaining = exp.n_timesteps - model.num_timesteps
    start = time.time()
    if remaining > 0:
        learn_kwargs: dict[str, Any] = {"progress_bar": exp.progress}
        if exp.log_interval > 0:
            learn_kwargs["log_interval"] = exp.log_interval
        model.learn(remaining, callback=callbacks, reset_num_timesteps=not resume, **learn_kwargs)
    elif meta_eval.last_result is None:
        meta_eval.init_callback(model)
        meta_eval.evaluate()
    train_time = time.time() - start
    model.save(os.path.join(run_dir, exp.env))
    result = meta_eval.last_result
    assert result is not None
    title = (
        f"Zero-shot return on the {len(result.tasks)} test tasks of {exp.env} "
        f"({exp.algo}, seed {exp.seed}, {model.num_timesteps} steps)"
    )
    write_return_table(result, run_dir, title=title)
    print(format_return_table(result, title))
    if exp.video > 0:
        from sb3_melts.common.video import record_videos

        paths = record_videos(
            model,
            lambda: make_env(exp, "test", "rgb_array", context_size),
            result.tasks,
            exp.video,
            os.path.join(run_dir, "videos"),
        )
        print(f"Videos: {', '.join(paths)}")
    env.close()
    eval_env.close()
    k = dpmm_n_components(model)
    return {
        "run_dir": run_dir,
        "algo": exp.algo,
        "env": exp.env,
        "seed": exp.seed,
        "timesteps": int(model.num_timesteps),
        "train_time_s": train_time,
        "zero_shot_return": result.mean,
        "per_base_task": result.per_base_task(),
        "n_components": k,
    }


def _run_ray(experiments: list[Experiment], address: str | None, argv: list[str] | None) -> list[dict[str, Any]]:
    try:
        import ray
        from ray import tune
    except ImportError:
        raise ConfigError("--ray needs Ray Tune, an optional extra: pip install 'sb3-melts[ray]' (ray[tune])") from None
    run_dirs = [next_run_dir(e.log_folder, e.algo, e.env) for e in experiments]
    trials = [{"index": i, "run_dir": os.path.abspath(d)} for i, d in enumerate(run_dirs)]
    payload = [e.as_dict() for e in experiments]

    def trainable(config: dict[str, Any]) -> None:
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        th.set_num_threads(1)
        data = dict(payload[config["trial"]["index"]])
        exp = Experiment(**data)
        exp.log_folder = os.path.dirname(os.path.dirname(config["trial"]["run_dir"]))
        summary = run_experiment(exp, run_dir=config["trial"]["run_dir"], argv=argv)
        tune.report(
            {"zero_shot_return": summary["zero_shot_return"], "timesteps": summary["timesteps"], "run_dir": summary["run_dir"]}
        )

    if not ray.is_initialized():
        ray.init(address=address, include_dashboard=False, log_to_driver=True, ignore_reinit_error=True)
    storage = os.path.abspath(os.path.join(experiments[0].log_folder, "ray_results"))
    tuner = tune.Tuner(
        tune.with_resources(trainable, {"cpu": 1}),
        param_space={"trial": tune.grid_search(trials)},
        run_config=tune.RunConfig(storage_path=storage, name=f"{experiments[0].algo}_{experiments[0].env}", verbose=1),
    )
    results = tuner.fit()
    summaries = []
    for res in results:
        if res.error is not None:
            raise RuntimeError(f"A Ray trial failed: {res.error}")
        summaries.append(dict(res.metrics))
    return summaries


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    """Command-line entry point (``python train.py ...`` / ``sb3-melts-train ...``)."""
    parser = make_parser()
    try:
        experiments, args = build_experiments(argv)
        if args.resume is not None:
            exp = read_run_config(args.resume)
            # what may change between the legs of a run; everything else comes from its config.yml
            for name in ("n_timesteps", "eval_freq", "save_freq", "device", "num_threads", "verbose", "video", "log_interval"):
                if getattr(args, name) is not None:
                    setattr(exp, name, getattr(args, name))
            exp.progress = args.progress
            _check_device(exp.device)
            for name in ("algo", "env"):
                given = getattr(args, name)
                if given is not None and given != getattr(exp, name):
                    raise ConfigError(
                        f"--resume {args.resume!r} was trained with {name} {getattr(exp, name)!r}, not {given!r}"
                    )
            from sb3_melts.common.checkpoint import latest_checkpoint, read_meta

            latest = latest_checkpoint(args.resume)
            if latest is None:
                raise ConfigError(
                    f"--resume {args.resume!r} has no complete checkpoint (checkpoints/latest); was it run with --save-freq?"
                )
            try:
                read_meta(latest)
            except ValueError as err:
                raise ConfigError(str(err)) from None
            return [run_experiment(exp, run_dir=args.resume, argv=argv, resume=True)]
        if args.ray:
            summaries = _run_ray(experiments, args.ray_address, argv)
        else:
            summaries = [run_experiment(exp, argv=argv) for exp in experiments]
    except ConfigError as err:
        parser.error(str(err))
    if len(summaries) > 1:
        from scipy import stats

        returns = np.array([s["zero_shot_return"] for s in summaries])
        half = stats.t.ppf(0.975, len(returns) - 1) * returns.std(ddof=1) / math.sqrt(len(returns))
        print(f"Zero-shot return over {len(returns)} seeds: {returns.mean():.2f} +/- {half:.2f} (95% Student-t interval)")
    return summaries


if __name__ == "__main__":
    main()
