"""
Checkpoints that let a run be killed at any moment and resumed: model (with every optimizer), replay buffer,
the DPMM prior's state, the random number generators and the counters, written atomically.

Layout inside a run directory::

    checkpoints/
        latest                  # name of the newest complete checkpoint (replaced atomically)
        ckpt_<timesteps>/
            model.zip           # SB3 save: policy, all optimizers (SAC's and the task-inference ones)
            replay_buffer.pkl   # SB3's save_replay_buffer (a pickle)
            state.json          # RNG states, counters, the prior's state_dict, callback states, ... (no pickle:
            state.npz           #   the structure in JSON, the arrays in an npz; see sb3_melts.common.state_files)
            meta.json           # format tag, algo, env, timesteps, the size and SHA-256 of every file above

A checkpoint is first written to a temporary folder and renamed into place; only then is ``latest`` replaced
(``os.replace`` is atomic on POSIX), so a kill at any point leaves the previous checkpoint intact. The file sizes and
SHA-256 checksums in ``meta.json`` let a resumed run tell a truncated or altered checkpoint (a full disk, a copy cut
short, flipped bytes, an edited ``state.json``) from an intact one before loading anything; :func:`resume_checkpoint`
then falls back to the newest intact older one. The checksums detect damage and naive edits, not an attacker who
rewrites ``meta.json`` as well (there is no key): load checkpoints you trust.

Only ``model.zip`` and ``replay_buffer.pkl`` unpickle when loaded (SB3's formats): load checkpoints you trust.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import numbers
import os
import pickle
import random
import shutil
import time
import warnings
import zipfile
import zlib
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_melts.common.state_files import load_state, save_state

FORMAT = "sb3-melts-checkpoint/2"
CHECKPOINT_DIR = "checkpoints"
LATEST = "latest"
#: complete checkpoints a run keeps by default (``train.py --keep-checkpoints``): the newest and one to fall back on
KEEP_CHECKPOINTS = 2


def get_prior(model: Any) -> Any:
    """The task prior of a MELTS model (``model.prior``, with ``state_dict``), or None for a plain SB3 model."""
    return getattr(model, "prior", None)


def save_model(model: BaseAlgorithm, path: str) -> str:
    """
    ``model.save`` made atomic: the zip is written to a temporary file in the same folder, flushed, then moved over
    ``path`` with ``os.replace``, so a kill at any moment leaves either the previous file or the new one, never a
    truncated zip.

    :param model: the model
    :param path: the destination (``.zip`` is added when missing, as SB3 does)
    :return: the written path
    """
    final = path if path.endswith(".zip") else path + ".zip"
    folder, name = os.path.split(final)
    tmp = os.path.join(folder, f".{name}.{os.getpid()}.tmp.zip")
    try:
        model.save(tmp)
        with open(tmp, "rb") as file:
            os.fsync(file.fileno())
        os.replace(tmp, final)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return final


def rng_state(model: BaseAlgorithm) -> dict[str, Any]:
    """Every generator a training run draws from: python, numpy, torch (and CUDA), the envs' and the action space's."""
    state: dict[str, Any] = {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": th.get_rng_state(),
        "cuda": th.cuda.get_rng_state_all() if th.cuda.is_available() else None,
        "action_space": model.action_space.np_random.bit_generator.state if model.action_space is not None else None,
        "envs": None,
    }
    env = model.get_env()
    if env is not None:
        try:
            state["envs"] = [g.bit_generator.state for g in env.get_attr("np_random")]
        except (AttributeError, TypeError):
            state["envs"] = None
    return state


def set_rng_state(model: BaseAlgorithm, state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` saved (after ``load``, which reseeds everything with the run's seed)."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    th.set_rng_state(state["torch"])
    if state.get("cuda") is not None and th.cuda.is_available():
        th.cuda.set_rng_state_all(state["cuda"])
    if state.get("action_space") is not None and model.action_space is not None:
        model.action_space.np_random.bit_generator.state = state["action_space"]
    env = model.get_env()
    if env is not None and state.get("envs") is not None:
        generators = env.get_attr("np_random")
        if len(generators) == len(state["envs"]):
            for i, (gen, saved) in enumerate(zip(generators, state["envs"], strict=True)):
                gen.bit_generator.state = saved
                env.set_attr("np_random", gen, indices=[i])
    if env is not None and state.get("envs") is not None:
        # load() called env.seed(seed); that seed would be used at the next reset and undo the restore
        if hasattr(env, "_reset_seeds"):
            env._reset_seeds()


def _truncate_last_transitions(model: BaseAlgorithm) -> None:
    """
    Mark the newest transition of every env in the buffer as a time-limit truncation.

    The env cannot be restored mid-episode, so a resumed run starts a fresh episode; the interrupted one must
    end in the buffer (``dones`` + ``timeouts``: SB3 then still bootstraps from its last next observation).
    """
    buffer = getattr(model, "replay_buffer", None)
    if buffer is None or (buffer.pos == 0 and not buffer.full):
        return
    last = (buffer.pos - 1) % buffer.buffer_size
    buffer.dones[last] = 1.0
    buffer.timeouts[last] = 1.0


def check_keep(keep: int) -> None:
    """:raises ValueError: unless ``keep`` (complete checkpoints to keep) is an int >= 1"""
    if isinstance(keep, bool) or not isinstance(keep, numbers.Integral) or keep < 1:
        raise ValueError(f"keep must be an int >= 1 (complete checkpoints to keep), got {keep!r}")


def save_checkpoint(
    model: BaseAlgorithm,
    run_dir: str,
    meta: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
    keep: int = KEEP_CHECKPOINTS,
) -> str:
    """
    Write a checkpoint of ``model`` into ``<run_dir>/checkpoints/`` atomically.

    :param model: the model being trained
    :param run_dir: the run directory
    :param meta: JSON-able facts about the run (algo, env) stored in ``meta.json``
    :param extra: state of the caller (callback states, ...) stored in ``state.json`` / ``state.npz``: dicts, lists,
        tuples, numbers, strings, arrays (see :mod:`sb3_melts.common.state_files`)
    :param keep: number of complete checkpoints to keep (>= 1)
    :return: the checkpoint's folder
    """
    check_keep(keep)
    root = os.path.join(run_dir, CHECKPOINT_DIR)
    os.makedirs(root, exist_ok=True)
    name = f"ckpt_{model.num_timesteps}"
    tmp = os.path.join(root, f".tmp_{name}_{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    os.makedirs(tmp)
    model.save(os.path.join(tmp, "model.zip"))
    if getattr(model, "replay_buffer", None) is not None:
        model.save_replay_buffer(os.path.join(tmp, "replay_buffer.pkl"))
    prior = get_prior(model)
    state = {
        "num_timesteps": model.num_timesteps,
        "episode_num": model._episode_num,
        "n_updates": getattr(model, "_n_updates", None),
        "rng": rng_state(model),
        "prior": None if prior is None else prior.state_dict(),
        "extra": extra or {},
        "time": time.time(),
    }
    save_state(os.path.join(tmp, "state"), state)
    names = sorted(os.listdir(tmp))
    files = {name: os.path.getsize(os.path.join(tmp, name)) for name in names}
    digests = {name: sha256_of(os.path.join(tmp, name)) for name in names}
    facts = {"format": FORMAT, "num_timesteps": model.num_timesteps, **(meta or {}), "files": files, "sha256": digests}
    with open(os.path.join(tmp, "meta.json"), "w") as file:
        json.dump(facts, file, indent=2)
    for path in os.listdir(tmp):  # flush data before the rename makes the checkpoint visible
        with open(os.path.join(tmp, path), "rb") as file:
            os.fsync(file.fileno())
    final = os.path.join(root, name)
    if os.path.exists(final):  # a second checkpoint at the same step: move the first aside, never delete it first
        os.rename(final, os.path.join(root, f".tmp_old_{name}_{os.getpid()}"))
    os.rename(tmp, final)
    pointer = os.path.join(root, f".{LATEST}.tmp")
    with open(pointer, "w") as file:
        file.write(name + "\n")
        file.flush()
        os.fsync(file.fileno())
    os.replace(pointer, os.path.join(root, LATEST))
    # prune: oldest complete checkpoints beyond `keep`, and temporary folders of killed writers
    complete = sorted((d for d in os.listdir(root) if d.startswith("ckpt_") and d != name), key=lambda d: int(d.split("_")[1]))
    for old in complete[: max(len(complete) - (keep - 1), 0)]:
        shutil.rmtree(os.path.join(root, old), ignore_errors=True)
    for stale in (d for d in os.listdir(root) if d.startswith(".tmp_")):
        shutil.rmtree(os.path.join(root, stale), ignore_errors=True)
    return final


def list_checkpoints(run_dir: str) -> list[str]:
    """:return: the run's checkpoint folders (``ckpt_<timesteps>``), newest first"""
    root = os.path.join(run_dir, CHECKPOINT_DIR)
    if not os.path.isdir(root):
        return []
    names = [d for d in os.listdir(root) if d.startswith("ckpt_") and d[len("ckpt_") :].isdigit()]
    return [os.path.join(root, d) for d in sorted(names, key=lambda d: int(d[len("ckpt_") :]), reverse=True)]


def latest_checkpoint(run_dir: str) -> str | None:
    """
    :param run_dir: a run directory
    :return: the checkpoint ``checkpoints/latest`` names, or None when the run has none or it does not exist
    """
    pointer = os.path.join(run_dir, CHECKPOINT_DIR, LATEST)
    if not os.path.isfile(pointer):
        return None
    with open(pointer) as file:
        name = file.read().strip()
    path = os.path.join(run_dir, CHECKPOINT_DIR, name)
    return path if os.path.isfile(os.path.join(path, "meta.json")) else None


def read_meta(checkpoint: str) -> dict[str, Any]:
    """:return: the checkpoint's ``meta.json`` (raises ValueError for a foreign folder)."""
    try:
        with open(os.path.join(checkpoint, "meta.json")) as file:
            meta = json.load(file)
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"{checkpoint!r} is not a readable sb3-melts checkpoint: {err}") from None
    if meta.get("format") == "sb3-melts-checkpoint/1":
        raise ValueError(
            f"{checkpoint!r} was written by an older sb3-melts (format 'sb3-melts-checkpoint/1', whose state is a "
            f"pickle); this version reads {FORMAT!r}: resume it with the version that wrote it"
        )
    if meta.get("format") != FORMAT:
        raise ValueError(f"{checkpoint!r} has format {meta.get('format')!r}, expected {FORMAT!r}")
    return meta


# a resume verifies a checkpoint more than once (the CLI's check, the fallback loop, the load): hash each file once
_DIGESTS: dict[tuple[str, int, int], str] = {}


def sha256_of(path: str) -> str:
    """:return: the hex SHA-256 of a file, read in 1 MiB blocks (cached by path, size and modification time)"""
    stat = os.stat(path)
    key = (os.path.abspath(path), stat.st_size, stat.st_mtime_ns)
    if key not in _DIGESTS:
        digest = hashlib.sha256()
        with open(path, "rb") as file:
            for block in iter(lambda: file.read(1 << 20), b""):
                digest.update(block)
        _DIGESTS[key] = digest.hexdigest()
    return _DIGESTS[key]


def verify_checkpoint(checkpoint: str) -> dict[str, Any]:
    """
    Check that every file of a checkpoint is there with the size and SHA-256 it was written with (nothing is
    loaded). A checkpoint written before ``meta.json`` recorded checksums is checked by size only, with a warning.

    :return: its ``meta.json``
    :raises ValueError: naming the missing, truncated or altered file
    """
    meta = read_meta(checkpoint)
    digests = meta.get("sha256")
    if not isinstance(meta.get("files"), dict) or (digests is not None and not isinstance(digests, dict)):
        raise ValueError(f"{checkpoint!r}: meta.json lists no files; it was not written by sb3-melts")
    if digests is not None and set(digests) != set(meta["files"]):
        raise ValueError(f"{checkpoint!r}: meta.json's checksums do not list the files it lists (altered meta.json)")
    for name, size in meta["files"].items():
        path = os.path.join(checkpoint, name)
        if os.path.basename(name) != name or not os.path.isfile(path):
            raise ValueError(f"{checkpoint!r}: {name} is missing")
        if os.path.getsize(path) != size:
            raise ValueError(f"{checkpoint!r}: {name} has {os.path.getsize(path)} bytes, {size} were written (truncated)")
        if digests is not None and sha256_of(path) != digests[name]:
            raise ValueError(
                f"{checkpoint!r}: {name} does not match the SHA-256 meta.json recorded for it (altered or damaged)"
            )
    if digests is None:
        warnings.warn(
            f"{checkpoint!r} records no checksums (written by an older sb3-melts): its files are checked by size only",
            stacklevel=2,
        )
    return meta


def intact_checkpoints(run_dir: str) -> tuple[list[str], list[str]]:
    """
    :return: (the checkpoints that pass :func:`verify_checkpoint`, newest first; a line for each that does not, and
        for a ``latest`` pointer that names a missing folder)
    """
    problems = []
    pointer = os.path.join(run_dir, CHECKPOINT_DIR, LATEST)
    if os.path.isfile(pointer):
        with open(pointer) as file:
            name = file.read().strip()
        if not os.path.isdir(os.path.join(run_dir, CHECKPOINT_DIR, name)):
            problems.append(f"checkpoints/latest names {name}, which does not exist")
    intact = []
    for path in list_checkpoints(run_dir):
        try:
            verify_checkpoint(path)
            intact.append(path)
        except ValueError as err:
            problems.append(str(err))
    return intact, problems


# what a damaged file raises while SB3, pickle or numpy reads it
_LOAD_ERRORS = (ValueError, KeyError, EOFError, OSError, zipfile.BadZipFile, pickle.UnpicklingError, zlib.error)


@contextlib.contextmanager
def _naming(checkpoint: str, name: str) -> Iterator[None]:
    """Re-raise what a damaged file raises while it is read as a ValueError naming the file."""
    try:
        yield
    except _LOAD_ERRORS as err:
        raise ValueError(f"{checkpoint!r}: {name} cannot be read ({type(err).__name__}: {err})") from None


def resume_checkpoint(run_dir: str, load: Callable[[str], Any]) -> tuple[Any, str]:
    """
    Load the newest intact checkpoint of a run with ``load(checkpoint)``, falling back to older ones (with a
    warning for each one skipped) when a checkpoint is truncated or cannot be read.

    :param run_dir: the run directory
    :param load: loads one checkpoint folder (e.g. through :func:`load_checkpoint`)
    :return: what ``load`` returned and the checkpoint it loaded
    :raises ValueError: when no checkpoint can be loaded, with the reason for each
    """
    candidates, problems = intact_checkpoints(run_dir)
    for path in candidates:
        try:
            result = load(path)
        except _LOAD_ERRORS as err:
            problems.append(str(err) if isinstance(err, ValueError) else f"{path!r}: {type(err).__name__}: {err}")
            continue
        for problem in problems:
            warnings.warn(f"Skipped a damaged checkpoint ({problem}); resuming from {path}", stacklevel=2)
        return result, path
    raise ValueError(f"{run_dir!r} has no intact checkpoint: " + "; ".join(problems or ["none was written"]))


def load_checkpoint(
    checkpoint: str, algo_class: type[BaseAlgorithm], env: VecEnv, device: str = "auto", **load_kwargs: Any
) -> tuple[BaseAlgorithm, dict[str, Any]]:
    """
    Rebuild a model from a checkpoint so that ``learn(..., reset_num_timesteps=False)`` continues it.

    :param checkpoint: the checkpoint folder (see :func:`resume_checkpoint`)
    :param algo_class: the model's class (``SAC``, ``SACMelts``)
    :param env: a fresh training env built as for the original run
    :param device: torch device
    :param load_kwargs: passed to ``algo_class.load``
    :return: the model and the caller's ``extra`` state
    """
    verify_checkpoint(checkpoint)
    state = load_state(os.path.join(checkpoint, "state"))  # before SB3's unpickling: ours runs no code
    with _naming(checkpoint, "model.zip"):
        model = algo_class.load(os.path.join(checkpoint, "model.zip"), env=env, device=device, **load_kwargs)
    buffer_path = os.path.join(checkpoint, "replay_buffer.pkl")
    if os.path.exists(buffer_path):
        with _naming(checkpoint, "replay_buffer.pkl"):
            model.load_replay_buffer(buffer_path)
    prior = get_prior(model)
    if prior is not None and state["prior"] is not None:
        prior.load_state_dict(state["prior"])
    model.num_timesteps = int(state["num_timesteps"])
    model._episode_num = int(state["episode_num"])
    if state.get("n_updates") is not None:
        model._n_updates = int(state["n_updates"])
    set_rng_state(model, state["rng"])
    _truncate_last_transitions(model)
    # the interrupted episode cannot be continued: learn() resets the envs when _last_obs is None
    model._last_obs = None  # type: ignore[assignment]
    return model, state["extra"]


class CheckpointCallback(BaseCallback):
    """
    Save a full checkpoint (:func:`save_checkpoint`) every ``save_freq`` environment steps.

    The checkpoint is written at the start of the first collection round at or after each multiple of
    ``save_freq`` (``_on_rollout_start``), when the previous round's transitions and its gradient steps are both done,
    and once more when training ends. A resumed run starts with exactly the collection round the interrupted one was
    about to start; only the interrupted episode differs (it cannot be restored mid-way, so a fresh one starts).

    :param save_freq: save every this many environment steps (over all envs)
    :param run_dir: the run directory
    :param meta: JSON-able facts stored in ``meta.json``
    :param extra_state: called at each save; returns the state to store (e.g. the eval callback's; see ``extra`` of
        :func:`save_checkpoint`)
    :param keep: complete checkpoints to keep
    :param verbose: 1 prints a line per checkpoint
    """

    def __init__(
        self,
        save_freq: int,
        run_dir: str,
        meta: dict[str, Any] | None = None,
        extra_state: Any = None,
        keep: int = KEEP_CHECKPOINTS,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose=verbose)
        if save_freq < 1:
            raise ValueError(f"save_freq must be >= 1, got {save_freq}")
        check_keep(keep)
        self.save_freq = save_freq
        self.run_dir = run_dir
        self.meta = meta or {}
        self.extra_state = extra_state
        self.keep = keep
        self._next_save = save_freq
        self._last_saved: int | None = None

    def _init_callback(self) -> None:
        self._last_saved = self.model.num_timesteps  # a resumed run's starting point is its checkpoint
        self._next_save = (self.model.num_timesteps // self.save_freq + 1) * self.save_freq

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        steps = self.model.num_timesteps
        if steps >= self._next_save:
            self._next_save = (steps // self.save_freq + 1) * self.save_freq
            self.save()

    def _on_training_end(self) -> None:
        if self._last_saved != self.model.num_timesteps:
            self.save()

    def save(self) -> str:
        """Write a checkpoint now."""
        extra = self.extra_state() if callable(self.extra_state) else {}
        path = save_checkpoint(self.model, self.run_dir, meta=self.meta, extra=extra, keep=self.keep)
        self._last_saved = self.model.num_timesteps
        if self.verbose >= 1:
            print(f"Checkpoint at {self.model.num_timesteps} steps: {path}")
        return path
