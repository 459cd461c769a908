from sb3_melts.melts.policies import MeltsPolicy, MlpPolicy
from sb3_melts.melts.sac_melts import InferredTask, SACMelts

__all__ = ["InferredTask", "MeltsPolicy", "MlpPolicy", "SACMelts"]
