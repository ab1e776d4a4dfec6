"""SAC (SB3's) with the stochastic parameterised squash and its classic baseline; their actors serve TQC too."""

from sb3_paramact.sac.policies import (
    SAC_POLICY_ALIASES,
    ClassicTanhSACPolicy,
    ParamTanhSACPolicy,
    StochasticClassicTanhActor,
    StochasticParamTanhActor,
)

__all__ = [
    "SAC_POLICY_ALIASES",
    "ClassicTanhSACPolicy",
    "ParamTanhSACPolicy",
    "StochasticClassicTanhActor",
    "StochasticParamTanhActor",
]
