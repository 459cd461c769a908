from sb3_melts.melts.algorithm import InferredTask, MeltsAlgorithm
from sb3_melts.melts.crossq_melts import CrossQMelts
from sb3_melts.melts.extractor import MeltsFeaturesExtractor
from sb3_melts.melts.policies import MeltsCrossQPolicy, MeltsPolicy, MeltsTQCPolicy, MlpPolicy
from sb3_melts.melts.sac_melts import SACMelts
from sb3_melts.melts.tqc_melts import TQCMelts

__all__ = [
    "CrossQMelts",
    "InferredTask",
    "MeltsAlgorithm",
    "MeltsCrossQPolicy",
    "MeltsFeaturesExtractor",
    "MeltsPolicy",
    "MeltsTQCPolicy",
    "MlpPolicy",
    "SACMelts",
    "TQCMelts",
]
