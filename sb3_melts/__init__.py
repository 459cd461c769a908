"""sb3-melts: MELTS (meta-RL with task self-discovery) on Stable-Baselines3."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from sb3_melts.version import __version__

if TYPE_CHECKING:
    from sb3_melts.melts import CrossQMelts, MeltsFeaturesExtractor, MeltsPolicy, SACMelts, TQCMelts

__all__ = ["CrossQMelts", "MeltsFeaturesExtractor", "MeltsPolicy", "SACMelts", "TQCMelts", "__version__"]


def __getattr__(name: str) -> Any:
    # the algorithms are imported on first use, so that sb3_melts.dpmm and sb3_melts.task_inference can be used
    # (and tested) without importing SB3
    if name in __all__ and name != "__version__":
        from sb3_melts import melts

        return getattr(melts, name)
    raise AttributeError(f"module 'sb3_melts' has no attribute {name!r}")
