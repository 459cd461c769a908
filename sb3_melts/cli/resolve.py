"""
From the command line and the config file to checked :class:`~sb3_melts.cli.experiment.Experiment` objects:
precedence (command line > config file > preset > constructor defaults), names and types of every value, the env
kwargs (by building the envs once). Nothing is trained or written here.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import difflib
import os
from typing import Any

import gymnasium as gym
import torch as th

from sb3_melts.cli.experiment import (
    ALGO_SPECS,
    ALGOS,
    CONFIG_KEYS,
    PRESETS,
    VEC_ENVS,
    Experiment,
    algo_class,
    melts_counterpart,
)
from sb3_melts.checks import check_seed
from sb3_melts.cli.parser import make_parser
from sb3_melts.cli.config import (
    ConfigError,
    check_type,
    constructor_parameters,
    load_yaml,
    parse_key_values,
    parse_value,
    suggest,
)


def check_env_id(env_id: str) -> str:
    """:return: the bare id of a registered env (``melts_envs:ID`` is accepted); ConfigError with suggestions else."""
    import melts_envs  # noqa: F401  (registers the ids)

    bare = env_id.split(":", 1)[1] if env_id.startswith("melts_envs:") else env_id
    if bare not in gym.registry:
        melts_ids = [k for k in gym.registry if k.startswith("Melts")]
        close = difflib.get_close_matches(bare, list(gym.registry), n=3, cutoff=0.6)
        hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
        raise ConfigError(f"Unknown env id {env_id!r}.{hint} melts_envs ids: {', '.join(melts_ids)}")
    return bare


def check_device(device: str) -> str:
    """
    :return: ``device``, which the API would take (same check, same message)
    :raises ConfigError: also for a CUDA device without CUDA (the API warns and runs on the CPU; a run asked for on
        the command line should not quietly take days on the wrong device)
    """
    from sb3_melts.melts.entry_checks import parse_device

    try:
        parsed = parse_device(device, "--device")
    except ValueError as err:
        raise ConfigError(str(err)) from None
    if parsed is not None and parsed.type == "cuda" and not th.cuda.is_available():
        raise ConfigError(f"Device {device!r} requested but CUDA is not available here; use --device cpu or auto")
    return device


def _parse_groups(hyperparams: dict[str, Any]) -> dict[str, Any]:
    """``hyperparams`` with the grouped kwargs a config may give as text (``"dict(ratio=2)"``) parsed."""
    return {k: parse_value(v) if k.endswith("_kwargs") and isinstance(v, str) else v for k, v in hyperparams.items()}


def _preset(name: str, hyperparams: dict[str, Any]) -> dict[str, Any]:
    """The preset with ``hyperparams`` on top; the grouped dict kwargs (task_inference_kwargs, ...) key by key."""
    hyperparams = _parse_groups(hyperparams)
    if name == "none":
        return copy.deepcopy(hyperparams)
    from sb3_melts.melts import presets

    return presets.merge(getattr(presets, name.upper()), hyperparams)


def resolve_hyperparams(algo: str, preset: str, hyperparams: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """
    Merge the preset with the given kwargs and check every name and type against the algorithm's constructor.

    For the SB3 baselines, MELTS-only kwargs (a preset's context_size, prior, ...) are set aside so that one
    config serves all algorithms with the same SAC settings, and for the Gaussian prior the DPMM's fit settings
    (the ``prior_kwargs`` of ``settings.DPMM_ONLY_PRIOR_KWARGS``); they are returned as ``ignored``.

    :return: (the constructor kwargs, the ignored ones)
    """
    from sb3_melts.melts.settings import MOVED_KWARGS

    spec = ALGO_SPECS[algo]
    merged = _preset(preset, hyperparams)
    from_preset_only = set(_preset(preset, {})) - set(hyperparams)  # e.g. tau, which CrossQ has not
    if spec.is_melts and "prior" in merged and merged["prior"] != spec.prior:
        raise ConfigError(
            f"--algo {algo} sets prior={spec.prior!r}; the hyperparameter prior={merged['prior']!r} contradicts it"
        )
    cls = algo_class(algo)
    params = constructor_parameters(cls)
    ignored: dict[str, Any] = {}
    counterpart = melts_counterpart(algo)
    melts_params = constructor_parameters(counterpart) if counterpart is not None else {}
    out: dict[str, Any] = {}
    for key, value in merged.items():
        if key in ("policy", "n_timesteps"):
            out[key] = value
            continue
        if key not in params:
            if key in melts_params or key in from_preset_only:
                ignored[key] = value
                continue
            moved = MOVED_KWARGS.get(key) if spec.is_melts else None
            if moved is not None:
                group, name = moved
                raise ConfigError(f"Hyperparameter {key!r} is now {group}['{name}']: write {group}:\"dict({name}=...)\"")
            raise ConfigError(suggest(key, params, f"hyperparameter for {algo} ({cls.__name__})"))
        if key in ("seed", "device", "env", "verbose", "tensorboard_log"):
            raise ConfigError(f"Set {key!r} with its own flag (--{key.replace('_', '-')}), not as a hyperparameter")
        out[key] = check_type(key, value, params[key].annotation, "hyperparams")
    policy_class = _policy_class(algo, cls, out.get("policy", "MlpPolicy"))
    if out.get("policy_kwargs"):
        out["policy_kwargs"], dropped = _check_policy_kwargs(algo, policy_class, out["policy_kwargs"])
        if dropped:
            ignored["policy_kwargs"] = dropped
    if spec.is_melts:
        out["prior"] = spec.prior
        _set_aside_dpmm_only(out, ignored)
    return out, ignored


def _set_aside_dpmm_only(out: dict[str, Any], ignored: dict[str, Any]) -> None:
    # one config serves melts_dpmm and melts_gauss: the DPMM's fit settings mean nothing to N(0, I), which refuses them
    from sb3_melts.melts.settings import DPMM_ONLY_PRIOR_KWARGS

    prior_kwargs = out.get("prior_kwargs")
    if out["prior"] == "dpmm" or not isinstance(prior_kwargs, dict):
        return
    dropped = {k: v for k, v in prior_kwargs.items() if k in DPMM_ONLY_PRIOR_KWARGS}
    if dropped:
        out["prior_kwargs"] = {k: v for k, v in prior_kwargs.items() if k not in dropped}
        ignored["prior_kwargs"] = dropped


def _policy_class(algo: str, cls: type, policy: Any) -> type:
    if isinstance(policy, str):
        if policy not in cls.policy_aliases:
            raise ConfigError(suggest(policy, cls.policy_aliases, f"policy for {algo} ({cls.__name__})"))
        return cls.policy_aliases[policy]
    return policy


def _check_policy_kwargs(algo: str, policy_class: type, policy_kwargs: dict[str, Any]) -> tuple[dict, dict]:
    """
    Check every policy kwarg's name and (nested) type against the policy's constructor.

    :return: (the kwargs for the policy, those set aside: a baseline drops what only the MELTS policy knows)
    """
    params = constructor_parameters(policy_class)
    counterpart = melts_counterpart(algo)
    melts_params = {} if counterpart is None else constructor_parameters(_policy_class(algo, counterpart, "MlpPolicy"))
    kept: dict[str, Any] = {}
    dropped: dict[str, Any] = {}
    for key, value in policy_kwargs.items():
        if key in params:
            kept[key] = check_type(f"policy_kwargs.{key}", value, params[key].annotation, "hyperparams")
        elif key in melts_params:
            dropped[key] = value
        else:
            raise ConfigError(suggest(key, params, f"policy_kwargs key for {algo} ({policy_class.__name__})"))
    return kept, dropped


def validate_model(exp: Experiment) -> None:
    """
    Build the experiment's model once, on the CPU, with throw-away envs, so that the model's own checks judge every
    value (the API's ValueErrors: ``learning_rate:-1``, ``context_size:0``, ...) before any run folder exists.

    :raises ConfigError: with the model's message, on one line
    """
    from sb3_melts.cli.envs import make_train_env

    cls = algo_class(exp.algo)
    kwargs = copy.deepcopy(exp.hyperparams)  # SB3 writes into policy_kwargs
    policy = kwargs.pop("policy", "MlpPolicy")
    envs = []
    try:
        # the env's ContextObservation checks context_size too
        envs.append(make_train_env(dataclasses.replace(exp, vec_env="dummy")))
        cls(policy, envs[0], seed=exp.seed, device="cpu", verbose=0, **kwargs)
    # AssertionError: SB3 checks some policy_kwargs with assert
    except (ValueError, TypeError, AssertionError) as err:
        message = " ".join(str(err).split())
        raise ConfigError(f"Bad hyperparameters for --algo {exp.algo} ({cls.__name__}): {message}") from None
    finally:
        for env in envs:
            env.close()


def read_config(path: str | None) -> dict[str, Any]:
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


#: integer settings with a lower bound, and --save-freq (which may not be 0)
INT_CHECKS = {
    "eval_episodes": 1,
    "few_shot": 0,
    "n_envs": 1,
    "video": 0,
    "latent_points": 0,
    "keep_checkpoints": 1,
    "save_freq": None,
}


def check_ints(ints: dict[str, int]) -> None:
    """:raises ConfigError: for a value of :data:`INT_CHECKS` below its bound, or ``save_freq`` 0."""
    for name, minimum in INT_CHECKS.items():
        if minimum is not None and ints[name] < minimum:
            raise ConfigError(f"--{name.replace('_', '-')} must be >= {minimum}, got {ints[name]}")
    if ints["save_freq"] == 0:
        raise ConfigError("--save-freq must be a positive number of env steps, or -1 for no checkpoints")


def _check_progress() -> None:
    try:
        import rich  # noqa: F401
        import tqdm  # noqa: F401
    except ImportError:
        raise ConfigError("--progress needs tqdm and rich: pip install 'sb3-melts[extra]'") from None


def _check_seed(flag: str, seed: Any) -> int:
    try:  # the API's check (a run always has a seed here: None is refused)
        return check_seed(seed, flag, allow_none=False)  # type: ignore[return-value]
    except ValueError as err:
        raise ConfigError(str(err)) from None


def _seeds(args: argparse.Namespace, conf: dict[str, Any]) -> list[int]:
    seeds = args.seeds if args.seeds is not None else conf.get("seeds")
    if seeds is None:
        return [_check_seed("--seed", args.seed if args.seed is not None else conf.get("seed") or 0)]
    if args.seed is not None:
        raise ConfigError("Give either --seed or --seeds, not both")
    if not seeds:
        raise ConfigError("--seeds / seeds: is empty; give at least one seed, e.g. --seeds 0 1 2")
    if len(set(seeds)) != len(seeds):
        raise ConfigError(f"--seeds has duplicates: {seeds}")
    return [_check_seed("--seeds", seed) for seed in seeds]


def _most_threads() -> int:
    return max(256, 4 * (os.cpu_count() or 1))


def check_settings(ints: dict[str, int]) -> None:
    """:raises ConfigError: for --num-threads, --log-interval or --verbose outside their ranges"""
    threads = ints["num_threads"]
    if threads != -1 and not 1 <= threads <= _most_threads():
        raise ConfigError(f"--num-threads must be -1 (the libraries' defaults) or in [1, {_most_threads()}], got {threads}")
    if ints["log_interval"] != -1 and ints["log_interval"] < 1:
        raise ConfigError(f"--log-interval must be -1 (the default) or >= 1 episodes, got {ints['log_interval']}")
    if ints["verbose"] not in (0, 1, 2):
        raise ConfigError(f"--verbose must be 0, 1 or 2, got {ints['verbose']}")


def check_output_folder(flag: str, path: str) -> None:
    """
    ``-f`` / ``-tb``: a folder that exists and is writable, or one that can be made (its nearest existing parent
    is a writable folder); checked before any run folder is made.
    """
    if not path:
        return
    if os.path.exists(path):
        if not os.path.isdir(path):
            raise ConfigError(f"{flag} {path!r} exists and is not a folder; give a folder (it is made when missing)")
        if not os.access(path, os.W_OK | os.X_OK):
            raise ConfigError(f"{flag} {path!r} is not writable; give a folder you can write into")
        return
    parent = os.path.dirname(os.path.abspath(path))
    while not os.path.exists(parent):
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise ConfigError(f"{flag} {path!r} cannot be made: {parent!r} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {path!r} cannot be made: {parent!r} is not writable")


#: the run settings' defaults, read from :class:`Experiment` so that a value left out of both the command line and
#: the config file gets the default that ``config.yml`` documents
EXPERIMENT_DEFAULTS: dict[str, Any] = {
    f.name: f.default for f in dataclasses.fields(Experiment) if f.default is not dataclasses.MISSING
}

#: the integer run settings with a default (eval_freq ... verbose), checked together
INT_SETTINGS = tuple(name for name, kind in CONFIG_KEYS.items() if kind is int and name in EXPERIMENT_DEFAULTS)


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
    conf = read_config(args.conf)

    def pick(name: str, default: Any = dataclasses.MISSING) -> Any:
        if default is dataclasses.MISSING:
            default = EXPERIMENT_DEFAULTS[name]
        value = getattr(args, name, None)
        if value is not None:
            return value
        value = conf.get(name)
        return default if value is None else value

    algo = pick("algo", "melts_dpmm")
    if algo not in ALGOS:
        raise ConfigError(suggest(algo, ALGOS, "algo"))
    env_id = check_env_id(pick("env", "MeltsPoint-v0"))
    vec_env = pick("vec_env")
    if vec_env not in VEC_ENVS:
        raise ConfigError(suggest(vec_env, VEC_ENVS, "--vec-env"))
    preset = pick("preset")
    if preset not in PRESETS:
        raise ConfigError(suggest(preset, PRESETS, "preset"))
    device = check_device(pick("device"))
    n_timesteps = pick("n_timesteps", None)
    # -params on top of the config's hyperparams as the config goes on top of the preset: a group such as
    # task_inference_kwargs key by key, so that one CLI key does not drop the config's others
    from sb3_melts.melts import presets

    hyper = presets.merge(_parse_groups(dict(conf.get("hyperparams") or {})), parse_key_values(args.hyperparams, "-params"))
    if n_timesteps is None:
        n_timesteps = hyper.get("n_timesteps", 10_000)
    hyper.pop("n_timesteps", None)
    if not isinstance(n_timesteps, (int, float)) or isinstance(n_timesteps, bool) or n_timesteps < 1:
        raise ConfigError(f"n_timesteps must be a positive integer, got {n_timesteps!r}")
    hyperparams, ignored = resolve_hyperparams(algo, preset, hyper)
    env_kwargs = {**(conf.get("env_kwargs") or {}), **parse_key_values(args.env_kwargs, "--env-kwargs")}
    eval_env_kwargs = {**(conf.get("eval_env_kwargs") or {}), **parse_key_values(args.eval_env_kwargs, "--eval-env-kwargs")}
    for name, kwargs in (("env_kwargs", env_kwargs), ("eval_env_kwargs", eval_env_kwargs)):
        if "split" in kwargs:
            raise ConfigError(f"{name} must not set 'split': training uses the train split, evaluation the test split")

    ints = {name: pick(name) for name in INT_SETTINGS}
    check_ints(ints)
    check_settings(ints)
    check_output_folder("-f", pick("log_folder"))
    check_output_folder("-tb", pick("tensorboard_log"))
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
            log_folder=pick("log_folder"),
            tensorboard_log=pick("tensorboard_log"),
            progress=args.progress,
            ignored=ignored,
            **ints,
        )
        for seed in seeds
    ]
    # build the envs and the model once now so that bad env kwargs and hyperparameters fail before anything is written
    _probe_env(experiments[0])
    validate_model(experiments[0])
    return experiments, args


def _make_checked(exp: Experiment, **kwargs: Any) -> gym.Env:
    try:
        return gym.make(f"melts_envs:{exp.env}", **kwargs)
    except (TypeError, ValueError, IndexError, KeyError) as err:
        message = " ".join(str(err).split())
        raise ConfigError(f"Bad env kwargs for {exp.env} {kwargs}: {type(err).__name__}: {message}") from None


def _probe_env(exp: Experiment) -> None:
    """Build the train and test env once: bad env kwargs, a non-suite env or an empty test split fail here."""
    env = _make_checked(exp, **exp.env_kwargs)
    if not hasattr(env.unwrapped, "tasks"):
        env.close()
        suites = ", ".join(k for k in gym.registry if k.startswith("Melts"))
        raise ConfigError(
            f"{exp.env} is not a task suite ({type(env.unwrapped).__name__} has no tasks(split)): train.py trains on a "
            f"suite's train tasks and evaluates on its test tasks; use a melts_envs id: {suites}"
        )
    test = _make_checked(exp, split="test", **{**exp.env_kwargs, **exp.eval_env_kwargs})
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
