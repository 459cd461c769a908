from sb3_melts.version import __version__

__all__ = ["__version__"]
