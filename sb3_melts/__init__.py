from sb3_melts.melts import MeltsPolicy, SACMelts
from sb3_melts.version import __version__

__all__ = ["MeltsPolicy", "SACMelts", "__version__"]
