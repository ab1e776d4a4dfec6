"""The action heads every family shares: the layers, their options, the layout migration, freezing and scheduling."""

from sb3_paramact.heads.layers import ClassicTanh, ParamTanh, param_sigmoid, param_tanh
from sb3_paramact.heads.options import HEAD_VARIANTS, HeadOptions

__all__ = ["HEAD_VARIANTS", "ClassicTanh", "HeadOptions", "ParamTanh", "param_sigmoid", "param_tanh"]
