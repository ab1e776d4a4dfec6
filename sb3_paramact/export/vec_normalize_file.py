"""Read the statistics of a ``VecNormalize.save`` file without running code from it.

``VecNormalize.save`` pickles the whole wrapper, and ``pickle.load`` calls whatever the file names. This
reader allows only the globals such a file holds: numpy's array and scalar builders, ``VecNormalize`` and
``RunningMeanStd`` (rebuilt as plain records, their own code not run), ``OrderedDict``, and the gymnasium
spaces and numpy random generators of the saved spaces (replaced by inert stand-ins, as export needs no
space). Any other global is refused before it is imported. The statistics and settings are then checked and
copied into a fresh ``VecNormalize`` without an environment.
"""

from __future__ import annotations

import io
import numbers
import pickle
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import VecNormalize

#: Largest file read; an SB3 ``VecNormalize`` file of image statistics is a few megabytes.
MAX_FILE_BYTES = 1 << 30

_VEC_NORMALIZE = ("stable_baselines3.common.vec_env.vec_normalize", "VecNormalize")
_RUNNING_MEAN_STD = ("stable_baselines3.common.running_mean_std", "RunningMeanStd")
_SPACES = ("Box", "Dict", "Discrete", "MultiBinary", "MultiDiscrete", "Tuple")
_SPACE_MODULES = ("box", "dict", "discrete", "multi_binary", "multi_discrete", "tuple")
_BIT_GENERATORS = {
    "numpy.random._pcg64": ("PCG64", "PCG64DXSM"),
    "numpy.random._mt19937": ("MT19937",),
    "numpy.random._philox": ("Philox",),
    "numpy.random._sfc64": ("SFC64",),
    "numpy.random.bit_generator": ("SeedSequence", "__pyx_unpickle_SeedSequence"),
    "numpy.random._pickle": ("__generator_ctor", "__bit_generator_ctor", "__randomstate_ctor"),
    "numpy.random.mtrand": ("RandomState",),
}


class _Record:
    """A pickled object of an allowed class, kept as its state dict; no method of the real class runs."""

    label = "object"
    state: Any = None  # also for an object the file creates without a state

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __setstate__(self, state: Any) -> None:
        self.state = state


class _VecNormalizeRecord(_Record):
    """What the file stored for its ``VecNormalize``."""

    label = "VecNormalize"


class _RunningMeanStdRecord(_Record):
    """What the file stored for a ``RunningMeanStd``."""

    label = "RunningMeanStd"


class _Ignored(_Record):
    """A saved space or random generator: export does not need it, so it is built from nothing."""

    label = "gymnasium space or numpy random generator"


class _ArrayType:
    """Stands for ``numpy.ndarray`` in the file: an argument of ``_reconstruct``, never called."""


def _reconstruct(subtype: Any, shape: Any, dtype: Any) -> np.ndarray:
    """numpy's ``_reconstruct`` for the empty array that ``ndarray.__reduce__`` stores; the data comes after."""
    if subtype is not _ArrayType or tuple(shape) != (0,):
        raise pickle.UnpicklingError("it rebuilds an array otherwise than numpy saves one")
    from numpy._core import multiarray

    return np.asarray(multiarray._reconstruct(np.ndarray, (0,), dtype))


def _numpy_globals() -> dict[tuple[str, str], Any]:
    from numpy._core import multiarray, numeric

    found: dict[tuple[str, str], Any] = {("numpy", "ndarray"): _ArrayType, ("numpy", "dtype"): np.dtype}
    for core in ("numpy._core", "numpy.core"):  # numpy 2 and numpy 1 files
        found[(f"{core}.multiarray", "_reconstruct")] = _reconstruct
        found[(f"{core}.multiarray", "scalar")] = multiarray.scalar
        # Pickle protocol 5 (Python 3.14's default): np.frombuffer of the stored bytes, refusing object dtypes.
        found[(f"{core}.numeric", "_frombuffer")] = numeric._frombuffer  # type: ignore[attr-defined]
    return found


def _allowed_globals() -> dict[tuple[str, str], Any]:
    """(module, name) -> what the unpickler gets for it."""
    allowed = _numpy_globals()
    allowed[_VEC_NORMALIZE] = _VecNormalizeRecord
    allowed[_RUNNING_MEAN_STD] = _RunningMeanStdRecord
    allowed[("collections", "OrderedDict")] = OrderedDict
    for module, name in zip(_SPACE_MODULES, _SPACES):
        allowed[(f"gymnasium.spaces.{module}", name)] = _Ignored
    for module, names in _BIT_GENERATORS.items():
        allowed.update({(module, name): _Ignored for name in names})
    return allowed


class _RestrictedUnpickler(pickle.Unpickler):
    """Resolves only :func:`_allowed_globals`; refuses every other global without importing it."""

    allowed = _allowed_globals()

    def find_class(self, module: str, name: str) -> Any:
        try:
            return self.allowed[(module, name)]
        except KeyError:
            raise pickle.UnpicklingError(
                f"it refers to {module}.{name}, which a VecNormalize file does not hold"
            ) from None


def _state(record: Any, cls: type[_Record], what: str) -> dict[str, Any]:
    if not isinstance(record, cls) or not isinstance(record.state, dict):
        found = record.label if isinstance(record, _Record) else type(record).__name__
        raise ValueError(f"{what} is a {found}, not a saved {cls.label}")
    return record.state


def _statistics(record: Any, what: str) -> RunningMeanStd:
    """A ``RunningMeanStd`` from a record: float ``mean`` and ``var`` of one shape, finite, ``var >= 0``."""
    state = _state(record, _RunningMeanStdRecord, what)
    arrays: dict[str, Any] = {}
    for field in ("mean", "var"):
        value = state.get(field)
        # A scalar once updated: RunningMeanStd(shape=()) then holds numpy float64 scalars.
        if not isinstance(value, (np.ndarray, np.floating, float)) or np.asarray(value).dtype.kind != "f":
            raise ValueError(f"{what}.{field} is {type(value).__name__}, not a float array")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{what}.{field} holds non-finite values (NaN or inf)")
        arrays[field] = np.array(value, np.float64) if isinstance(value, np.ndarray) else np.float64(value)
    if np.shape(arrays["mean"]) != np.shape(arrays["var"]) or np.any(arrays["var"] < 0):
        raise ValueError(
            f"{what}.var has shape {np.shape(arrays['var'])} or negative values (mean {np.shape(arrays['mean'])})"
        )
    count = state.get("count", 0.0)
    if not isinstance(count, numbers.Real):
        raise ValueError(f"{what}.count is {type(count).__name__}, not a number")
    statistics = RunningMeanStd(shape=np.shape(arrays["mean"]))
    statistics.mean, statistics.var, statistics.count = arrays["mean"], arrays["var"], float(count)
    return statistics


def _observation_statistics(value: Any) -> RunningMeanStd | dict[str, RunningMeanStd]:
    if isinstance(value, dict):
        if not all(isinstance(key, str) for key in value):
            raise ValueError("obs_rms has keys that are not strings")
        return {key: _statistics(rms, f"obs_rms[{key!r}]") for key, rms in value.items()}
    return _statistics(value, "obs_rms")


def _number(state: dict[str, Any], field: str, default: float, positive: bool = False) -> float:
    value = state.get(field, default)
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(float(value)):
        raise ValueError(f"{field} is {value!r}, not a finite number")
    if positive and not float(value) > 0:
        raise ValueError(f"{field} is {value!r}; it must be > 0")
    return float(value)


def _flag(state: dict[str, Any], field: str, default: bool) -> bool:
    value = state.get(field, default)
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{field} is {value!r}, not True or False")
    return bool(value)


def _rebuild(state: dict[str, Any]) -> VecNormalize:
    """A ``VecNormalize`` without an environment, holding the checked statistics and settings of ``state``."""
    norm_obs = _flag(state, "norm_obs", True)
    obs_rms = _observation_statistics(state.get("obs_rms")) if norm_obs else None
    keys = state.get("norm_obs_keys")
    if isinstance(obs_rms, dict):
        keys = list(obs_rms) if keys is None else keys  # files before SB3 stored norm_obs_keys
        if not isinstance(keys, list) or not set(keys) <= set(obs_rms):
            raise ValueError(f"norm_obs_keys {keys!r} are not keys of obs_rms {sorted(obs_rms)}")
    elif keys is not None:
        raise ValueError(f"norm_obs_keys is {keys!r}, but obs_rms is not per key")
    settings = dict(
        norm_obs=norm_obs,
        norm_obs_keys=keys,
        obs_rms=obs_rms,
        ret_rms=_statistics(state["ret_rms"], "ret_rms") if "ret_rms" in state else RunningMeanStd(shape=()),
        norm_reward=_flag(state, "norm_reward", True),
        training=_flag(state, "training", True),
        clip_obs=_number(state, "clip_obs", 10.0, positive=True),
        clip_reward=_number(state, "clip_reward", 10.0, positive=True),
        gamma=_number(state, "gamma", 0.99),
        epsilon=_number(state, "epsilon", 1e-8, positive=True),
    )
    vec_normalize = VecNormalize.__new__(VecNormalize)
    vec_normalize.__setstate__(settings)
    return vec_normalize


def read_vec_normalize(path: str | Path) -> VecNormalize:
    """Read a file written by ``VecNormalize.save`` without running code from it; no environment needed.

    The result holds the file's observation and return statistics and its settings (``norm_obs``,
    ``norm_obs_keys``, ``clip_obs``, ``epsilon``, ...), not its spaces; give it an env with ``set_venv``.

    :param path: A ``.pkl`` file written by ``VecNormalize.save``
    :raises FileNotFoundError: if the file does not exist
    :raises ValueError: naming the file, if it is not a saved ``VecNormalize``, refers to any other class or
        function, or holds statistics that are not finite float arrays
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"VecNormalize file {str(path)!r} does not exist")
    size = path.stat().st_size
    if size > MAX_FILE_BYTES:
        raise ValueError(f"{str(path)!r} is {size} bytes, more than a VecNormalize file ({MAX_FILE_BYTES}); not read")
    try:
        content = path.read_bytes()
    except OSError as error:
        raise ValueError(f"cannot read VecNormalize file {str(path)!r}: {error.strerror or error}") from error
    try:
        # From memory: a length in the file then cannot make the unpickler wait for or allocate more than it holds.
        stored = _RestrictedUnpickler(io.BytesIO(content)).load()
        return _rebuild(_state(stored, _VecNormalizeRecord, "its content"))
    except Exception as error:  # a corrupt pickle raises anything from UnpicklingError to EOFError
        raise ValueError(f"{str(path)!r} is not a saved VecNormalize (nothing in it was run): {error}") from error
