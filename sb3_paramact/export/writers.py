"""Write a :class:`~sb3_paramact.export.graph.DeployedActor` to ONNX or TorchScript, and check the file.

Each file carries a JSON description (inputs, outputs, action bounds, what is baked in) under the key
:data:`METADATA_KEY`: ONNX ``metadata_props``, TorchScript ``_extra_files``.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import json
import logging
import os
import signal
import tempfile
import warnings
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.vec_env import VecNormalize

from sb3_paramact.export.graph import DeployedActor

#: The ONNX opset of the exported graphs (the version torch's dynamo exporter emits natively).
ONNX_OPSET = 18
METADATA_KEY = "sb3_paramact"
#: Largest absolute difference from ``predict`` that the check after export accepts.
CHECK_ATOL = 1e-5
#: Batch sizes of the check after export: batch 1 and a batch of several.
CHECK_BATCH_SIZES: tuple[int, ...] = (1, 7)


def as_policy(model: BaseAlgorithm | BasePolicy) -> BasePolicy:
    """Return the policy of ``model`` (a model or a policy).

    :raises TypeError: for anything else
    """
    if isinstance(model, BaseAlgorithm):
        return model.policy
    if isinstance(model, BasePolicy):
        return model
    raise TypeError(f"model must be an SB3 model (BaseAlgorithm) or policy (BasePolicy), got {type(model)}")


def describe(actor: DeployedActor, policy: BasePolicy, file_format: str, vec_normalize: VecNormalize | None) -> dict:
    """The JSON-able description stored in the exported file.

    :param actor: The exported module
    :param policy: The policy it was built from
    :param file_format: ``"onnx"`` or ``"torchscript"``
    :param vec_normalize: The ``VecNormalize`` baked in, or ``None``
    """
    from sb3_paramact import __version__

    assert isinstance(policy.action_space, spaces.Box)
    normalized = sorted(actor.normalizers.keys())
    data: dict[str, Any] = {
        "format": file_format,
        "sb3_paramact_version": __version__,
        "policy_class": f"{type(policy).__module__}.{type(policy).__qualname__}",
        "inputs": [
            dict(name=s.name, key=s.key, shape=["batch", *s.shape], dtype=s.dtype, channels_last=s.channels_last)
            for s in actor.specs
        ],
        "outputs": actor.output_names,
        "action_shape": ["batch", *actor.action_shape],
        "action_low": policy.action_space.low.tolist(),
        "action_high": policy.action_space.high.tolist(),
        "baked_in": {
            "preprocessing": "SB3 preprocess_obs (images / 255 when normalize_images, float cast)",
            "vec_normalize": normalized,
            "unscale_action": actor.squash_output,
            "clip_to_bounds": actor.clip,
        },
    }
    if vec_normalize is not None and normalized:
        data["baked_in"]["vec_normalize_clip_obs"] = float(vec_normalize.clip_obs)
        data["baked_in"]["vec_normalize_epsilon"] = float(vec_normalize.epsilon)
    if file_format == "onnx":
        data["opset"] = ONNX_OPSET
    return data


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence the exporters' own notices (deprecations, "torchvision is not installed"): nothing a user can act on."""
    logger = logging.getLogger("torch.onnx")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def _prepare(
    model: BaseAlgorithm | BasePolicy, vec_normalize: VecNormalize | None, activation_params: bool, channels_last: bool
) -> tuple[BasePolicy, DeployedActor]:
    policy = as_policy(model)
    return policy, DeployedActor(policy, vec_normalize, activation_params, channels_last).eval()


def export_onnx(
    model: BaseAlgorithm | BasePolicy,
    path: str | Path,
    vec_normalize: VecNormalize | None = None,
    activation_params: bool = False,
    channels_last: bool = False,
    check: bool = True,
) -> Path:
    """Export the deterministic actor of ``model`` to an ONNX file (opset :data:`ONNX_OPSET`, dynamic batch).

    Inputs are ``obs`` (or ``obs_<key>`` per ``Dict`` key) of shape ``(batch, *obs_shape)`` in the
    observation space's dtype; outputs are ``action`` ``(batch, *action_shape)`` in float32, equal to
    ``model.predict(obs, deterministic=True)``, and with ``activation_params`` also ``k`` and ``x0``.

    :param model: A TD3, DDPG, SAC, TQC or CrossQ model, or its policy
    :param path: File to write (one self-contained ``.onnx`` file)
    :param vec_normalize: The ``VecNormalize`` the model was trained with, to bake in its obs normalisation
    :param activation_params: Also output the learned ``k`` and ``x0`` per actuator
    :param channels_last: Take image observations as ``(H, W, C)`` (the env's layout before SB3's
        ``VecTransposeImage``) and transpose them in the graph
    :param check: Run the file in onnxruntime and compare with ``predict`` (and ``k``, ``x0`` with the actor's)
    :return: The path written
    :raises RuntimeError: if the check finds a difference above :data:`CHECK_ATOL` (the file is deleted)
    :raises ImportError: without ``onnxscript`` (or ``onnxruntime`` for the check): the ``export`` extra
    """
    _require("onnxscript", "torch's ONNX exporter")
    policy, actor = _prepare(model, vec_normalize, activation_params, channels_last)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    inputs = actor.example_inputs(batch_size=2)
    batch = th.export.Dim("batch", min=1)
    with _quiet(), th.no_grad():
        program = th.onnx.export(
            actor,
            inputs,
            input_names=[spec.name for spec in actor.specs],
            output_names=actor.output_names,
            opset_version=ONNX_OPSET,
            dynamo=True,
            dynamic_shapes=(tuple({0: batch} for _ in inputs),),
            verbose=False,
        )
    assert program is not None
    program.model.metadata_props[METADATA_KEY] = json.dumps(describe(actor, policy, "onnx", vec_normalize))

    def verify(written: Path) -> None:
        if check:
            check_onnx(written, policy, actor, vec_normalize)
        else:
            _require("onnx", "reading the exported ONNX file back").load(str(written))

    write_replacing(path, lambda tmp: program.save(str(tmp), external_data=False), verify)
    return path


def export_torchscript(
    model: BaseAlgorithm | BasePolicy,
    path: str | Path,
    vec_normalize: VecNormalize | None = None,
    activation_params: bool = False,
    channels_last: bool = False,
    check: bool = True,
) -> Path:
    """Export the deterministic actor of ``model`` to a TorchScript file that ``torch.jit.load`` reads alone.

    ``module(*obs)`` takes the tensors in the order of the file's metadata ``inputs`` and returns the
    action (or ``(action, k, x0)`` with ``activation_params``), as :func:`export_onnx`.

    :param model: A TD3, DDPG, SAC, TQC or CrossQ model, or its policy
    :param path: File to write
    :param vec_normalize: The ``VecNormalize`` the model was trained with, to bake in its obs normalisation
    :param activation_params: Also output the learned ``k`` and ``x0`` per actuator
    :param channels_last: Take image observations as ``(H, W, C)`` (the env's layout before SB3's
        ``VecTransposeImage``) and transpose them in the graph
    :param check: Load the file again and compare with ``predict``
    :return: The path written
    :raises RuntimeError: if the check finds a difference above :data:`CHECK_ATOL` (the file is deleted)
    """
    policy, actor = _prepare(model, vec_normalize, activation_params, channels_last)
    path = Path(path)
    with _quiet(), th.no_grad():
        # No check_trace: the check below runs the saved file at batch sizes other than the traced one.
        traced = th.jit.trace(actor, actor.example_inputs(batch_size=2), check_trace=False)
        traced = th.jit.freeze(traced)
        extra = {METADATA_KEY: json.dumps(describe(actor, policy, "torchscript", vec_normalize))}
        # Serialised in memory and written by Python: torch's own file writer aborts the process on a full disk.
        buffer = io.BytesIO()
        th.jit.save(traced, buffer, _extra_files=extra)

    def verify(written: Path) -> None:
        if check:
            check_torchscript(written, policy, actor, vec_normalize)
        else:
            th.jit.load(str(written))

    write_replacing(path, lambda tmp: tmp.write_bytes(buffer.getvalue()), verify)
    return path


class WriteError(OSError):
    """An exported file could not be written; its message names the file and says whether the old one is kept."""

    def __str__(self) -> str:
        return str(self.strerror)


#: The temporary files being written now, for :func:`remove_temporary_files`.
_TEMPORARY_FILES: set[Path] = set()


def remove_temporary_files() -> None:
    """Remove the temporary files of the writes in progress: for a signal handler that ends the process at once."""
    for tmp in list(_TEMPORARY_FILES):
        tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def _stop_signals_held() -> Iterator[None]:
    """Hold SIGINT and SIGTERM back while the block runs; one that came meanwhile is handled after it."""
    held = {signal.SIGINT, signal.SIGTERM}
    if not hasattr(signal, "pthread_sigmask"):  # Windows: no signal masks
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def write_replacing(path: Path, write: Callable[[Path], object], verify: Callable[[Path], None]) -> None:
    """Write a file through a temporary file beside it: ``write(tmp)``, ``verify(tmp)``, then rename to ``path``.

    On any failure (a full disk, a check that fails) the temporary file is removed and a file already at
    ``path`` is kept as it was; :func:`remove_temporary_files` removes it for a process ended by a signal.

    :param path: The file to (re)place
    :param write: Writes the content to the path it is given
    :param verify: Reads the written file back; raises if it is not right
    :raises WriteError: naming ``path``, if the file cannot be written
    """
    path = Path(path)
    tmp: Path | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        # The real suffix last: writers may pick the format from it.
        with _stop_signals_held():  # a signal between making and listing the file would leave it behind
            fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=f".tmp{path.suffix}")
            tmp = Path(name)
            _TEMPORARY_FILES.add(tmp)
        os.close(fd)
        write(tmp)
        verify(tmp)
        mask = os.umask(0o022)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # as open() would make it, not mkstemp's 0o600
        os.replace(tmp, path)
    except BaseException as error:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
        if isinstance(error, OSError) and error.filename != str(path):
            kept = "; the existing file is kept" if path.is_file() else ""
            raise WriteError(error.errno, f"cannot write {path}: {error.strerror or error}{kept}", str(path)) from error
        raise
    finally:
        if tmp is not None:
            _TEMPORARY_FILES.discard(tmp)


def read_metadata(path: str | Path) -> dict:
    """Return the description stored in an exported ONNX or TorchScript file (told apart by content).

    :param path: An exported file
    :raises ValueError: if the file holds no description (not written by this module)
    """
    path = Path(path)
    if zipfile.is_zipfile(path):  # TorchScript files are zip archives, ONNX files protobuf
        extra = {METADATA_KEY: ""}
        th.jit.load(str(path), _extra_files=extra)
        text = extra[METADATA_KEY]
    else:
        onnx = _require("onnx", "reading an ONNX file's description")
        props = {prop.key: prop.value for prop in onnx.load(str(path), load_external_data=False).metadata_props}
        text = props.get(METADATA_KEY, "")
    if not text:
        raise ValueError(
            f"{str(path)!r} has no {METADATA_KEY!r} description: it was not written by sb3_paramact.export"
        )
    return json.loads(text)


def _require(module: str, purpose: str) -> Any:
    """Import ``module`` or raise an ImportError that says how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError as error:
        raise ImportError(f"{purpose} needs {module}: pip install 'sb3-paramact[export]'") from error


def _expected(
    policy: BasePolicy, inputs: tuple[th.Tensor, ...], actor: DeployedActor, vec_normalize: VecNormalize | None
) -> list[np.ndarray]:
    """What the file must output for ``inputs``: ``predict``'s action, and the actor's ``(k, x0)``."""
    arrays = [tensor.numpy() for tensor in inputs]
    obs: Any = arrays[0] if actor.specs[0].key is None else {s.key: a for s, a in zip(actor.specs, arrays)}
    if vec_normalize is not None:
        obs = vec_normalize.normalize_obs(obs)
    expected = [policy.predict(obs, deterministic=True)[0]]
    if actor.activation_params:
        obs_tensor, _ = policy.obs_to_tensor(obs)
        with th.no_grad():
            expected += [t.cpu().numpy() for t in policy.actor.activation_parameters(obs_tensor)]  # type: ignore[union-attr, operator]
    return expected


def _check(
    path: Path,
    name: str,
    run: Callable[[tuple[th.Tensor, ...]], list[np.ndarray]],
    policy: BasePolicy,
    actor: DeployedActor,
    vec_normalize: VecNormalize | None,
) -> None:
    """Compare every output of the file with :func:`_expected` at :data:`CHECK_BATCH_SIZES`; delete it if wrong."""
    for batch_size in CHECK_BATCH_SIZES:
        inputs = actor.example_inputs(batch_size=batch_size, seed=batch_size)
        for output, got, expected in zip(
            actor.output_names, run(inputs), _expected(policy, inputs, actor, vec_normalize)
        ):
            error = float(np.max(np.abs(got - expected.reshape(got.shape))))
            if not error <= CHECK_ATOL:
                path.unlink()
                raise RuntimeError(
                    f"the exported {name} file's {output!r} differs from the model's by {error:.3g} (> {CHECK_ATOL}) "
                    f"at batch size {batch_size}, so it was deleted; please report this with the policy class "
                    f"{type(policy).__name__}"
                )


def check_onnx(path: Path, policy: BasePolicy, actor: DeployedActor, vec_normalize: VecNormalize | None) -> None:
    """Run an exported ONNX file in onnxruntime and compare it with ``predict`` at batch 1 and 7.

    :param path: The exported file (deleted if the check fails)
    :param policy: The policy it was exported from
    :param actor: The module it was exported from (for its inputs)
    :param vec_normalize: The ``VecNormalize`` baked in, or ``None``
    :raises RuntimeError: if an output differs by more than :data:`CHECK_ATOL`
    """
    onnxruntime = _require("onnxruntime", "checking the exported ONNX file (check=False skips it)")
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = [spec.name for spec in actor.specs]

    def run(inputs: tuple[th.Tensor, ...]) -> list[np.ndarray]:
        return session.run(None, dict(zip(names, (t.numpy() for t in inputs))))

    _check(path, "ONNX", run, policy, actor, vec_normalize)


def check_torchscript(path: Path, policy: BasePolicy, actor: DeployedActor, vec_normalize: VecNormalize | None) -> None:
    """Load an exported TorchScript file and compare it with ``predict`` at batch 1 and 7.

    :param path: The exported file (deleted if the check fails)
    :param policy: The policy it was exported from
    :param actor: The module it was exported from (for its inputs)
    :param vec_normalize: The ``VecNormalize`` baked in, or ``None``
    :raises RuntimeError: if an output differs by more than :data:`CHECK_ATOL`
    """
    loaded = th.jit.load(str(path))

    def run(inputs: tuple[th.Tensor, ...]) -> list[np.ndarray]:
        with th.no_grad():
            out = loaded(*inputs)
        return [t.numpy() for t in (out if isinstance(out, tuple) else (out,))]

    _check(path, "TorchScript", run, policy, actor, vec_normalize)
