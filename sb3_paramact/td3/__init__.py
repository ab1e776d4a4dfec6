"""TD3 and DDPG (SB3's) with the parameterised and classic action heads."""

from sb3_paramact.td3.policies import (
    POLICY_ALIASES,
    ClassicTanhActor,
    ClassicTanhPolicy,
    CnnClassicTanhPolicy,
    CnnParamTanhPolicy,
    MultiInputClassicTanhPolicy,
    MultiInputParamTanhPolicy,
    ParamTanhActor,
    ParamTanhPolicy,
)

__all__ = [
    "POLICY_ALIASES",
    "ClassicTanhActor",
    "ClassicTanhPolicy",
    "CnnClassicTanhPolicy",
    "CnnParamTanhPolicy",
    "MultiInputClassicTanhPolicy",
    "MultiInputParamTanhPolicy",
    "ParamTanhActor",
    "ParamTanhPolicy",
]
