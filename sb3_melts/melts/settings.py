"""The MELTS settings of the algorithm classes, grouped and validated once, before anything is built.

``task_inference_kwargs`` and ``prior_kwargs`` are dicts, in the manner of SB3's ``policy_kwargs``: each key is a
field of :class:`TaskInferenceSettings` or :class:`PriorSettings`, and a key left out keeps its default. The
backbone's own arguments (``batch_size``, ``gamma``, ...) are checked by :func:`check_backbone_arguments`.
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Callable, Mapping
from typing import Any, Literal, get_args

import torch as th

from sb3_melts.checks import (
    check_bool,
    check_choice,
    check_float,
    check_gamma,
    check_int,
    check_n_steps,
    check_optional_int,
    check_probe_steps,
    check_sizes,
)
from sb3_melts.common.buffers import RECONSTRUCTIONS, Reconstruction
from sb3_melts.common.probes import DEFAULT_PROBE, PROBES, Probe
from sb3_melts.common.recency import Recency, check_recency
from sb3_melts.task_inference.init import WeightInit, check_weight_init
from sb3_melts.task_inference.losses import LossWeights

SacContext = Literal["sample", "mean"]
NextContext = Literal["shifted", "exact", "same"]
SAC_CONTEXTS: tuple[str, ...] = get_args(SacContext)
NEXT_CONTEXTS: tuple[str, ...] = get_args(NextContext)
#: episode transitions decoded per window by default: the 3-seed CheetahDir setting of docs/learning.md, about 12x
#: less decoder work than a 200-step episode with the same per-window mean error in expectation
AUTO_RECONSTRUCTION_ROWS = 17


def check_sac_context(value: Any, name: str = "sac_context") -> SacContext:
    """The one check of ``sac_context`` (the settings' and the policy's)."""
    return check_choice(name, value, SAC_CONTEXTS)  # type: ignore[return-value]


def check_next_context(value: Any, name: str = "next_context") -> NextContext:
    """The one check of ``next_context`` (the settings' and the policy's)."""
    return check_choice(name, value, NEXT_CONTEXTS)  # type: ignore[return-value]


def check_probe_next_context(probe_steps: int, next_context: str, name: str = "probe_steps") -> None:
    """
    ``probe_steps`` with ``next_context``: the settings' and :class:`~sb3_melts.melts.latents.TaskLatents`' check.

    :param probe_steps: the probe's steps (0: no probe, anything goes)
    :param next_context: z of s' in the Bellman target
    :param name: how ``probe_steps`` came in, for the message
    :raises ValueError: for a probe with any ``next_context`` but ``"same"``
    """
    if probe_steps and next_context != "same":
        raise ValueError(
            f"{name}={probe_steps} needs next_context='same' (z' = z), got next_context={next_context!r}: with the "
            "probe's rows first, the window of s' is not a shift of the window of s"
        )


@dataclasses.dataclass(frozen=True)
class TaskInferenceSettings:
    """
    How the task-inference model is built and trained, and how z reaches the backbone. The defaults are the CPU
    learning setting of ``docs/learning.md``; ``presets.REFERENCE`` has the reference's values named below.

    :param batch_size: windows per task-inference step (the reference: 4,096)
    :param ratio: task-inference steps per backbone gradient step; fractions accumulate over calls (the reference:
        128 / 2,048 = 1/16)
    :param lr: Adam learning rate of the encoder and of the decoders (the reference: 3e-4)
    :param encoder_hidden_dim: GRU width (``None``: 5 * row_dim, the reference's 235 on Half-Cheetah)
    :param state_decoder_arch: hidden sizes of the s' decoder (``None``: the reference's rule, [170, 170] there)
    :param reward_decoder_arch: hidden sizes of the r decoder (``None``: [170, 170, 85] there)
    :param reconstruction: ``"episode"`` (the reference: every transition of the window's episode, from one z) or
        ``"window"`` (the window's transitions and the current one: use it when tasks switch inside episodes)
    :param max_reconstruction_steps: cap on the episode length reconstructed (default: the longest episode seen)
    :param reconstruction_rows: with ``reconstruction="episode"``, decode this many of the episode's transitions per
        window, drawn uniformly without replacement at each step (an unbiased estimate of the same per-window mean
        error); ``None``: all of them, as the reference; ``"auto"`` (the default): :data:`AUTO_RECONSTRUCTION_ROWS`
        with ``reconstruction="episode"``, and nothing to set with ``"window"``
    :param decode_chunk_rows: decode at most about this many target rows at a time (whole windows per chunk),
        accumulating the gradients: the same step with the activations of one chunk alive instead of every row's (a
        reference step decodes 4,096 x 200 rows; ``BENCHMARKS.md`` has the peaks of both). ``None``: one pass
    :param state_loss_weight: weight of the next-state MSE (per dim) in the loss (the reference: 1/3)
    :param reward_loss_weight: weight of the reward MSE (the reference: 1/3)
    :param kl_weight: beta of the KL term (the reference: 5e-4)
    :param recency: task-inference sampling weights: ``"linear"`` (the reference, newest 0.9 to oldest 0.1),
        ``"paper"`` (eq. 31) or ``"uniform"``
    :param sac_context: ``"sample"`` (the reference) or ``"mean"``: z given to the backbone's updates and to the
        stochastic actor (deterministic actions always use the mean)
    :param next_context: z of s' in the Bellman target: ``"same"`` (z' = z, the reference and the default: with the z'
        of a window that has seen the transition just taken, the critic's TD error carries the change of belief and did
        not fit on MeltsCheetahVel-v0, docs/learning.md), ``"shifted"`` or ``"exact"``
    :param weight_init: ``"pytorch"`` (PyTorch's defaults) or ``"reference"`` (the reference code's rlkit
        initialisation of the decoders: fan-in uniform hidden layers with biases 0.1, last layers uniform in +-3e-3; the
        GRU and the posterior heads keep PyTorch's defaults there too). A deviation option, off by default
    :param context_encoder_class: the context encoder's class (``None``: the GRU ``ContextEncoder``); built as
        ``cls(row_dim, hidden_dim)``, called as ``encoder(contexts, masks) -> (B, hidden_dim)``. Only the GRU has a
        numpy mirror for acting; any other class acts through torch
    :param probe_steps: an exploratory prefix (a deviation from the reference, which has none: 0, the default): the
        first ``probe_steps`` actions of every episode, in training and in evaluation, are the open-loop ``probe``'s
        instead of the policy's, and the window keeps those transitions for the rest of the episode beside the last
        ``context_size`` (:class:`~sb3_melts.common.wrappers.ContextObservation`). The probe's steps count in the
        episode's return. Needs ``next_context="same"``
    :param probe: the open-loop probe of ``probe_steps``: ``"sine"`` or ``"random"`` (:mod:`sb3_melts.common.probes`)
    :param standardize_targets: weigh the squared error of each dim of s' and of r by the inverse of its running
        variance (the MSE of standardised targets, as TIGR and CEMRL standardise), instead of the raw MSE (the
        reference, whose next-state term is far larger than its reward term on the Half-Cheetah suites)
    """

    batch_size: int = 256
    ratio: float = 1.0 / 8.0
    lr: float = 3e-4
    encoder_hidden_dim: int | None = 64
    state_decoder_arch: list[int] | None = None
    reward_decoder_arch: list[int] | None = None
    reconstruction: Reconstruction = "episode"
    max_reconstruction_steps: int | None = None
    reconstruction_rows: int | Literal["auto"] | None = "auto"
    decode_chunk_rows: int | None = 32_768
    state_loss_weight: float = 1.0 / 3.0
    reward_loss_weight: float = 1.0 / 3.0
    kl_weight: float = 5e-4
    recency: Recency = "linear"
    sac_context: SacContext = "sample"
    next_context: NextContext = "same"
    weight_init: WeightInit = "pytorch"
    context_encoder_class: type | None = None
    probe_steps: int = 0
    probe: Probe = DEFAULT_PROBE
    standardize_targets: bool = False

    def __post_init__(self) -> None:
        name = "task_inference_kwargs"
        if self.reconstruction_rows == "auto":
            rows = AUTO_RECONSTRUCTION_ROWS if self.reconstruction == "episode" else None
            object.__setattr__(self, "reconstruction_rows", rows)
        fields: dict[str, Callable[[str, Any], Any]] = {
            "batch_size": check_int,
            "ratio": lambda n, v: check_float(n, v, minimum=0.0),
            "lr": lambda n, v: check_float(n, v, minimum=0.0, exclusive_minimum=True),
            "encoder_hidden_dim": check_optional_int,
            "state_decoder_arch": check_sizes,
            "reward_decoder_arch": check_sizes,
            "reconstruction": lambda n, v: check_choice(n, v, RECONSTRUCTIONS),
            "max_reconstruction_steps": check_optional_int,
            "reconstruction_rows": check_optional_int,
            "decode_chunk_rows": check_optional_int,
            "state_loss_weight": lambda n, v: check_float(n, v, minimum=0.0),
            "reward_loss_weight": lambda n, v: check_float(n, v, minimum=0.0),
            "kl_weight": lambda n, v: check_float(n, v, minimum=0.0),
            "recency": lambda n, v: check_recency(v, n),
            "sac_context": lambda n, v: check_sac_context(v, n),
            "next_context": lambda n, v: check_next_context(v, n),
            "weight_init": lambda n, v: check_weight_init(v, n),
            "probe_steps": lambda n, v: check_probe_steps(v, n),
            "probe": lambda n, v: check_choice(n, v, PROBES),
            "standardize_targets": check_bool,
        }
        for key, check in fields.items():
            object.__setattr__(self, key, check(f"{name}['{key}']", getattr(self, key)))
        encoder_class = self.context_encoder_class
        if encoder_class is not None and not (isinstance(encoder_class, type) and issubclass(encoder_class, th.nn.Module)):
            raise ValueError(f"{name}['context_encoder_class'] must be a torch.nn.Module class, got {encoder_class!r}")
        check_probe_next_context(self.probe_steps, self.next_context, f"{name}['probe_steps']")
        if self.reconstruction_rows is not None and self.reconstruction != "episode":
            raise ValueError(
                f"{name}['reconstruction_rows'] subsamples the episode's transitions: it needs reconstruction='episode', "
                f"got reconstruction={self.reconstruction!r} (whose targets are the window's own n_w + 1 rows)"
            )


#: the field metadata of a prior setting that only a fitted prior (``prior="dpmm"``) uses: the Gaussian prior refuses
#: it (:func:`check_prior_settings`) and ``train.py`` sets it aside for ``melts_gauss`` (:data:`DPMM_ONLY_PRIOR_KWARGS`)
DPMM_ONLY = {"dpmm_only": True}


@dataclasses.dataclass(frozen=True)
class PriorSettings:
    """
    When and on what the prior is refitted (``prior="dpmm"``; N(0, I) has nothing to fit), and the DPMM's own settings.
    The defaults are the CPU learning setting of ``docs/learning.md``; ``presets.REFERENCE`` has the reference's.

    :param fit_start: first DPMM fit once this many env steps are done (the reference: epoch 100, 1.6 M steps)
    :param fit_interval: env steps between refits (the reference: once per 16,000-step epoch)
    :param fit_n_latents: fit on the latent samples of the latest task-inference steps, up to this many (the
        reference: the 4,096 of the last step); with ``fit_recent``, the number of recent windows drawn
    :param fit_recent: ``None`` (the reference): fit on the latents of the latest task-inference steps, whose windows
        come from the whole buffer (recency-weighted); an int N: at each refit draw ``fit_n_latents`` windows
        uniformly from the newest N transitions (over all envs, as ``buffer_size``) and fit their latent samples, so
        that windows of the policy's early behaviour, which make clusters of their own, stay out of the fit
        (``docs/dpmm.md``)
    :param fit_min_context: with ``fit_recent``, draw only windows holding at least this many real transitions (the
        first steps of an episode carry little or no task information); 0: any window, the empty ones of episode
        starts included
    :param dpmm_kwargs: keyword arguments of :class:`sb3_melts.dpmm.DPMM` (its defaults are MELTS's)
    """

    fit_start: int = 20_000
    fit_interval: int = 10_000
    fit_n_latents: int = 4096
    fit_recent: int | None = dataclasses.field(default=None, metadata=DPMM_ONLY)
    fit_min_context: int = dataclasses.field(default=0, metadata=DPMM_ONLY)
    dpmm_kwargs: dict[str, Any] | None = dataclasses.field(default=None, metadata=DPMM_ONLY)

    def __post_init__(self) -> None:
        name = "prior_kwargs"
        object.__setattr__(self, "fit_start", check_int(f"{name}['fit_start']", self.fit_start, minimum=0))
        object.__setattr__(self, "fit_interval", check_int(f"{name}['fit_interval']", self.fit_interval))
        object.__setattr__(self, "fit_n_latents", check_int(f"{name}['fit_n_latents']", self.fit_n_latents, minimum=2))
        object.__setattr__(self, "fit_recent", check_optional_int(f"{name}['fit_recent']", self.fit_recent, minimum=1))
        object.__setattr__(self, "fit_min_context", check_int(f"{name}['fit_min_context']", self.fit_min_context, minimum=0))
        if self.fit_min_context and self.fit_recent is None:
            raise ValueError(
                f"{name}['fit_min_context'] picks the windows drawn for a fit: it needs fit_recent (the latents of the "
                f"task-inference steps carry no context length), got fit_recent=None"
            )
        if self.dpmm_kwargs is not None and not isinstance(self.dpmm_kwargs, Mapping):
            raise ValueError(f"{name}['dpmm_kwargs'] must be a dict of DPMM arguments, got {self.dpmm_kwargs!r}")


#: prior_kwargs that only a fitted prior (``prior="dpmm"``) uses: the fields of :class:`PriorSettings` marked
#: :data:`DPMM_ONLY`
DPMM_ONLY_PRIOR_KWARGS: tuple[str, ...] = tuple(
    f.name for f in dataclasses.fields(PriorSettings) if f.metadata.get("dpmm_only")
)


def check_prior_settings(prior: str, settings: PriorSettings) -> None:
    """
    :param prior: the prior's name (``"dpmm"`` or ``"gauss"``)
    :param settings: the prior's settings
    :raises ValueError: for a DPMM-only setting (:data:`DPMM_ONLY_PRIOR_KWARGS`) given a value with a prior that is
        never fitted (an empty ``dpmm_kwargs`` sets nothing and passes)
    """
    if prior == "dpmm":
        return
    for field in dataclasses.fields(settings):
        value = getattr(settings, field.name)
        if field.metadata.get("dpmm_only") and value != field.default and not (isinstance(value, Mapping) and not value):
            raise ValueError(
                f"prior_kwargs['{field.name}'] was given but prior={prior!r} has no DPMM and is never fitted; use "
                f"prior='dpmm' or leave {field.name} out"
            )


def learner_kwargs(settings: TaskInferenceSettings, prior_settings: PriorSettings) -> dict[str, Any]:
    """
    The keyword arguments of :class:`~sb3_melts.task_inference.learner.TaskInferenceLearner` that these settings
    give: the learner has no defaults of its own, so that these dataclasses are the one source of each value.

    :param settings: the task-inference settings
    :param prior_settings: the prior's settings (the refit schedule)
    :return: every argument of the learner after ``model`` and ``prior``
    """
    return dict(
        lr=settings.lr,
        weights=LossWeights(settings.state_loss_weight, settings.reward_loss_weight, settings.kl_weight),
        decode_chunk_rows=settings.decode_chunk_rows,
        ratio=settings.ratio,
        fit_start=prior_settings.fit_start,
        fit_interval=prior_settings.fit_interval,
        fit_n_latents=prior_settings.fit_n_latents,
        # a fit on recent windows draws its own latents at each refit (MeltsAlgorithm._fit_prior)
        pool_latents=prior_settings.fit_recent is None,
        standardize_targets=settings.standardize_targets,
    )


def settings_from_kwargs(cls: type[Any], name: str, kwargs: Mapping[str, Any] | None) -> Any:
    """
    :param cls: :class:`TaskInferenceSettings` or :class:`PriorSettings`
    :param name: the argument the dict came in (for the messages)
    :param kwargs: the dict (``None``: every default)
    :return: the validated settings
    :raises ValueError: for a key that is not a field (with the closest names) or a bad value
    """
    if kwargs is None:
        return cls()
    if not isinstance(kwargs, Mapping):
        raise ValueError(f"{name} must be a dict, got {kwargs!r}")
    fields = [f.name for f in dataclasses.fields(cls)]
    for key in kwargs:
        if key not in fields:
            close = difflib.get_close_matches(str(key), fields, n=3)
            hint = f" Did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
            raise ValueError(f"{name} has no setting {key!r}.{hint} Its settings: {', '.join(fields)}")
    return cls(**kwargs)


_BACKBONE_CHECKS: dict[str, Callable[[str, Any], Any]] = {
    "learning_rate": lambda n, v: v if callable(v) else check_float(n, v, minimum=0.0, exclusive_minimum=True),
    "buffer_size": check_int,
    "learning_starts": lambda n, v: check_int(n, v, minimum=0),
    "batch_size": check_int,
    "tau": lambda n, v: check_float(n, v, minimum=0.0, maximum=1.0, exclusive_minimum=True),
    "gamma": lambda n, v: check_gamma(v, n),
    "train_freq": lambda n, v: check_train_freq(v),
    "gradient_steps": lambda n, v: check_int(n, v, minimum=-1),
    "n_steps": lambda n, v: check_n_steps(v, n),
    "ent_coef": lambda n, v: check_ent_coef(v),
    "target_entropy": lambda n, v: v if v == "auto" else check_float(n, v),
    "target_update_interval": check_int,
    "sde_sample_freq": lambda n, v: check_int(n, v, minimum=-1),
    "stats_window_size": check_int,
    "top_quantiles_to_drop_per_net": lambda n, v: check_int(n, v, minimum=0),
    "policy_delay": check_int,
}


def check_backbone_arguments(arguments: Mapping[str, Any], context_size: int) -> None:
    """
    Check the off-policy arguments that SB3 takes as given (``batch_size=0`` would learn nothing, ``gamma=5`` would
    diverge, a negative ``learning_rate`` would ascend): ValueError naming the argument, before anything is built.

    :param arguments: the backbone's arguments by name (those this function knows are checked)
    :param context_size: the window size (the buffer must hold more rows than one window)
    """
    for name, value in arguments.items():
        if name in _BACKBONE_CHECKS:
            _BACKBONE_CHECKS[name](name, value)
    buffer_size = arguments.get("buffer_size")
    if buffer_size is not None and buffer_size <= context_size:
        raise ValueError(
            f"buffer_size must be larger than context_size={context_size} (a window needs its rows stored), got {buffer_size}"
        )


def check_train_freq(train_freq: Any) -> None:
    """``train_freq``: an integer >= 1 or a pair ``(integer >= 1, "step" | "episode")``."""
    if isinstance(train_freq, (tuple, list)):
        if len(train_freq) != 2 or train_freq[1] not in ("step", "episode"):
            raise ValueError(f"train_freq must be an integer or a pair (n, 'step' | 'episode'), got {train_freq!r}")
        check_int("train_freq[0]", train_freq[0])
    else:
        check_int("train_freq", train_freq)


def check_ent_coef(ent_coef: Any) -> None:
    """``ent_coef``: a positive number, ``"auto"`` or ``"auto_<initial value>"``."""
    if isinstance(ent_coef, str):
        head, _, initial = ent_coef.partition("_")
        if head != "auto" or (initial and not _positive_number_string(initial)):
            raise ValueError(f"ent_coef must be a positive number, 'auto' or 'auto_<positive number>', got {ent_coef!r}")
    else:
        check_float("ent_coef", ent_coef, minimum=0.0, exclusive_minimum=True)


def _positive_number_string(text: str) -> bool:
    try:
        value = float(text)
    except ValueError:
        return False
    return value > 0 and value != float("inf")


#: the grouped kwargs of the MELTS algorithms and the settings class that checks each
GROUPED_SETTINGS: dict[str, type] = {"task_inference_kwargs": TaskInferenceSettings, "prior_kwargs": PriorSettings}

#: former top-level kwargs and where they live now, for error messages that point there
MOVED_KWARGS: dict[str, tuple[str, str]] = {
    **{f"task_inference_{name}": ("task_inference_kwargs", name) for name in ("batch_size", "ratio", "lr")},
    **{
        name: ("task_inference_kwargs", name)
        for name in (
            "encoder_hidden_dim",
            "state_decoder_arch",
            "reward_decoder_arch",
            "reconstruction",
            "max_reconstruction_steps",
            "reconstruction_rows",
            "decode_chunk_rows",
            "state_loss_weight",
            "reward_loss_weight",
            "kl_weight",
            "recency",
            "sac_context",
            "next_context",
        )
    },
    **{f"prior_{name}": ("prior_kwargs", name) for name in ("fit_start", "fit_interval", "fit_n_latents")},
    "dpmm_kwargs": ("prior_kwargs", "dpmm_kwargs"),
}
