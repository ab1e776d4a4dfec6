"""Load a saved model zip (and its ``VecNormalize`` file) for export, with clear errors for bad files.

The algorithm is read off the zip: the policy class stored in its ``data`` entry decides which class
loads it. Like ``BaseAlgorithm.load``, this unpickles the file, which can run code from it: for a file of
unknown origin pass ``safe_env`` (and ``algo``) to load it with :mod:`sb3_paramact.common.safe_load` instead.
A ``VecNormalize`` file is always read without running code from it (:mod:`sb3_paramact.export.vec_normalize_file`).
"""

from __future__ import annotations

import base64
import json
import pickle
import zipfile
from pathlib import Path
from typing import Any

import cloudpickle
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecNormalize

from sb3_paramact.algorithms import algorithm_classes as all_algorithm_classes
from sb3_paramact.common.model_zip import ModelZip
from sb3_paramact.common.safe_load import file_algorithms, safe_load, stored_policy_reference, weights_only_reason
from sb3_paramact.export.vec_normalize_file import read_vec_normalize


def algorithm_classes() -> dict[str, type[BaseAlgorithm]]:
    """Algorithm name -> class, for the algorithms whose models can be exported (TQC, CrossQ with sb3-contrib)."""
    return all_algorithm_classes(("td3", "ddpg", "sac", "tqc", "crossq"))


def _policy_bases() -> list[tuple[type, type[BaseAlgorithm]]]:
    # Each family's own MlpPolicy base; TD3's covers DDPG, which uses the same policies (TD3.load reads its files).
    return [(algo.policy_aliases["MlpPolicy"], algo) for name, algo in algorithm_classes().items() if name != "ddpg"]


def _read_data(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise FileNotFoundError(f"model file {str(path)!r} does not exist")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{str(path)!r} is not a zip file; expected an SB3 model saved with model.save()")
    # Read within safe_load's size limits: the file may be of unknown origin (--safe-env).
    with ModelZip(path) as archive:
        if "data" not in archive.names():
            raise ValueError(f"{str(path)!r} is a zip file but not an SB3 model: it has no 'data' entry")
        blob = archive.read("data")
    try:
        data = json.loads(blob.decode("utf-8"))
    except (UnicodeDecodeError, RecursionError, ValueError) as error:  # ValueError: JSONDecodeError and the like
        raise ValueError(f"{str(path)!r} is a corrupt SB3 model file: {error}") from None
    if not isinstance(data, dict):
        raise ValueError(f"{str(path)!r} is a corrupt SB3 model file: its 'data' entry is not a JSON object")
    return data


def policy_class_of(path: str | Path) -> type:
    """Return the policy class stored in an SB3 model zip (unpickled, as ``load`` does).

    :param path: A file written by ``model.save``
    :raises FileNotFoundError: if the file does not exist
    :raises ValueError: if it is not an SB3 model zip, is corrupt, or its policy class cannot be imported
    """
    path = Path(path)
    entry = _read_data(path).get("policy_class")
    if not isinstance(entry, dict) or ":serialized:" not in entry:
        raise ValueError(f"{str(path)!r} is not an SB3 model file: its 'data' has no serialized policy_class")
    try:
        policy_class = cloudpickle.loads(base64.b64decode(entry[":serialized:"].encode()))
    except Exception as error:  # unpickling can raise anything, e.g. ModuleNotFoundError for a missing package
        module = entry.get("__module__", "?")
        raise ValueError(
            f"cannot read the policy class of {str(path)!r} (defined in module {module!r}): {error}"
        ) from error
    if not isinstance(policy_class, type):
        raise ValueError(f"{str(path)!r} is a corrupt SB3 model file: policy_class is {policy_class!r}, not a class")
    return policy_class


def algorithm_for(policy_class: type) -> type[BaseAlgorithm]:
    """Return the algorithm class that loads models of ``policy_class``.

    :raises ValueError: for a policy of an algorithm that cannot be exported
    """
    for base, algo in _policy_bases():
        if issubclass(policy_class, base):
            return algo
    names = ", ".join(base.__name__ for base, _ in _policy_bases())
    raise ValueError(
        f"policy {policy_class.__module__}.{policy_class.__qualname__} cannot be exported: "
        f"export supports subclasses of {names} (TD3, DDPG, SAC, TQC, CrossQ)"
    )


def check_algo_of_file(path: str | Path, algo: str, algorithms: dict[str, type[BaseAlgorithm]]) -> None:
    """Refuse a model file whose policy class belongs to another algorithm than ``algo``, before loading it.

    The class is read off the file without unpickling (:func:`sb3_paramact.common.safe_load.file_algorithms`); a
    class registered on no algorithm (a custom policy) passes, and loading decides.

    :param path: A file written by ``model.save``
    :param algo: The algorithm asked for, a key of ``algorithms``
    :param algorithms: Algorithm name -> class, the algorithms the caller accepts
    :raises ValueError: if the file's policy class is registered on other algorithms only, naming them
    """
    held = file_algorithms(path, algorithms)
    if held and algo not in held:
        module, name = stored_policy_reference(path)
        raise ValueError(
            f"{str(path)!r} holds a {' or '.join(held)} model (policy {module}.{name}), not a {algo} model: "
            f"use --algo {' or '.join(held)}, or leave it out to read the algorithm off the file"
        )


def _one_line(error: BaseException) -> str:
    """The message of ``error`` in one line: the reason of a ``weights_only`` refusal, else its first line."""
    if isinstance(error, pickle.UnpicklingError):
        return "torch.load(weights_only=True) refuses its weights: they hold more than tensors " + (
            f"({weights_only_reason(error)})"
        )
    lines = str(error).strip().splitlines()
    return lines[0] if lines else type(error).__name__


def load_model(path: str | Path, algo: str | None = None, safe_env: str | None = None) -> BaseAlgorithm:
    """Load an SB3 model zip on the CPU for export; the algorithm comes from the stored policy class.

    :param path: A file written by ``model.save``
    :param algo: Force the algorithm (one of :func:`algorithm_classes`); ``None`` reads it off the file
    :param safe_env: Load without unpickling anything (:func:`sb3_paramact.common.safe_load.safe_load`), for a
        file of unknown origin: the id of the gymnasium environment whose spaces the model has; needs ``algo``
    :raises FileNotFoundError: if the file does not exist
    :raises ValueError: for a non-zip, corrupt or non-model file, an unknown ``algo``, a file of another
        algorithm than ``algo``, an unknown ``safe_env``, weights that ``torch.load(weights_only=True)``
        refuses, or an unsupported policy
    """
    import sb3_paramact  # noqa: F401  (registers the package's policy names, which saved files may use)

    algos = algorithm_classes()
    if algo is not None and algo not in algos:
        raise ValueError(f"algo must be one of {sorted(algos)} or None, got {algo!r}")
    if safe_env is not None:
        if algo is None:
            raise ValueError("safe_env needs algo: without unpickling, the file does not say its algorithm")
        _read_data(Path(path))  # the same clear errors for a bad file
        check_algo_of_file(path, algo, algos)
        import gymnasium as gym

        try:
            env = gym.make(safe_env)
        except gym.error.Error as error:
            raise ValueError(f"safe_env {safe_env!r} is not a gymnasium environment id: {_one_line(error)}") from None
        return safe_load(path, algos[algo], env, device="cpu", buffer_size=1)  # no replay buffer to export
    if algo is None:
        algo_class = algorithm_for(policy_class_of(path))
    else:
        check_algo_of_file(path, algo, algos)
        policy_class = policy_class_of(path)  # the same clear errors for a bad file
        held = algorithm_for(policy_class)
        if not issubclass(algos[algo], held):  # a custom policy class, which the registered names do not know
            raise ValueError(
                f"{str(path)!r} holds a {held.__name__} model (policy {policy_class.__qualname__}), "
                f"not a {algo} model: use --algo {held.__name__.lower()}, or leave it out"
            )
        algo_class = algos[algo]
    try:
        return algo_class.load(path, device="cpu")
    except Exception as error:
        raise ValueError(f"cannot load {str(path)!r} as a {algo_class.__name__} model: {_one_line(error)}") from error


def load_vec_normalize(path: str | Path) -> VecNormalize:
    """Read the ``VecNormalize`` statistics saved by ``vec_normalize.save(path)``, running no code from the file.

    No environment is needed; see :func:`sb3_paramact.export.vec_normalize_file.read_vec_normalize`.

    :param path: A ``.pkl`` file written by ``VecNormalize.save``
    :raises FileNotFoundError: if the file does not exist
    :raises ValueError: if the file is not a saved ``VecNormalize`` or refers to any other class or function
    """
    return read_vec_normalize(path)
