"""Export to ONNX and TorchScript: the exported actor equals ``model.predict(obs, deterministic=True)``.

Every policy form (Mlp, Cnn, MultiInput x ParamTanh, Classic x TD3, DDPG; SB3's TD3 and SAC, sb3-contrib's
TQC, CrossQ) on asymmetric action bounds, after a few gradient steps, on random and on real
observations, at batch 1 and batch N; the files load in a fresh process with torch or onnxruntime alone.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import onnxruntime
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import DDPG, PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from stable_baselines3.sac.policies import Actor as SACActor
from stable_baselines3.sac.policies import SACPolicy

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact import ParamTanhActor, ParamTanhPolicy
from sb3_paramact.caps import CAPSSAC, CAPSTD3
from sb3_paramact.cli import main as cli_main
from sb3_paramact.export import (
    ONNX_OPSET,
    DeployedActor,
    export_onnx,
    export_torchscript,
    load_model,
    read_metadata,
)
from tests.envs import BoundsEnv

try:
    from sb3_contrib import TQC, CrossQ

    from sb3_paramact.caps.tqc import CAPSTQC
except ImportError:  # the `contrib` (or `zoo`) extra brings it; without it the TQC and CrossQ forms are left out
    TQC = CAPSTQC = CrossQ = None

LOW, HIGH = [-2.0, 0.0], [1.0, 5.0]
ATOL = 1e-5
BATCH = 9
IMAGE = (1, 36, 36)  # the smallest image NatureCNN takes, channel first (no VecTransposeImage)


def images(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` random uint8 images: a random brightness each (so that NatureCNN's features vary) plus noise."""
    level = rng.integers(0, 256, size=(n, 1, 1, 1))
    return np.clip(level + rng.integers(-30, 31, size=(n, *IMAGE)), 0, 255).astype(np.uint8)


class ImageEnv(gym.Env):
    """Random uint8 images (or a ``Dict`` of an image and a vector) with the test's asymmetric action bounds.

    :param dict_obs: Observe ``{"image": ..., "vec": ...}`` instead of the image alone
    :param channels_last: Images ``(H, W, C)``, which SB3 wraps in ``VecTransposeImage``
    """

    def __init__(self, dict_obs: bool = False, channels_last: bool = False) -> None:
        self.channels_last = channels_last
        image = spaces.Box(0, 255, IMAGE[1:] + IMAGE[:1] if channels_last else IMAGE, np.uint8)
        vec = spaces.Box(-np.inf, np.inf, (3,), np.float32)
        self.observation_space = spaces.Dict({"image": image, "vec": vec}) if dict_obs else image
        self.action_space = spaces.Box(np.array(LOW, np.float32), np.array(HIGH, np.float32))
        self._t = 0

    def _obs(self) -> Any:
        image = images(self.np_random, 1)[0]
        image = image.transpose(1, 2, 0) if self.channels_last else image
        if isinstance(self.observation_space, spaces.Dict):
            return {"image": image, "vec": self.np_random.standard_normal(3).astype(np.float32)}
        return image

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[Any, dict]:
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict]:
        self._t += 1
        reward = -float(np.abs(np.asarray(action) - (self.action_space.low + self.action_space.high) / 2).sum())
        return self._obs(), reward, False, self._t >= 10, {}


@dataclass(frozen=True)
class Form:
    """One policy form: algorithm, policy name, observation kind, extra policy and algorithm kwargs."""

    algo: type[BaseAlgorithm]
    policy: str
    obs: str = "mlp"  # "mlp", "cnn" or "dict"
    kwargs: dict[str, Any] = field(default_factory=dict)
    algo_kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def id(self) -> str:
        extra = "-".join(f"{k}={v}" for k, v in {**self.kwargs, **self.algo_kwargs}.items())
        return "-".join(filter(None, [self.algo.__name__, self.policy, extra]))


HEADS: tuple[str, ...] = ("ParamTanh", "ClassicTanh")
OBS_FORMS: tuple[tuple[str, str], ...] = (("", "mlp"), ("Cnn", "cnn"), ("MultiInput", "dict"))
STOCHASTIC: tuple[type[BaseAlgorithm], ...] = (SAC, *((TQC,) if TQC is not None else ()))
HEAD_OPTIONS = dict(branch_from="features", squash="sigmoid", weight_norm=True)
SDE = dict(use_sde=True)

#: Every head of every algorithm in every observation form, the head options and gSDE, SB3's own policies,
#: and the CAPS algorithms (same policies, CAPS in the loss only).
MODEL_LIST: list[Form] = [
    *(
        Form(algo, f"{prefix}{head}Policy", obs)
        for algo in (TD3, DDPG, *STOCHASTIC)
        for head in HEADS
        for prefix, obs in OBS_FORMS
    ),
    *(Form(algo, f"{head}Policy", algo_kwargs=SDE) for algo in STOCHASTIC for head in HEADS),
    Form(TD3, "ParamTanhPolicy", kwargs=HEAD_OPTIONS),
    Form(DDPG, "ClassicTanhPolicy", kwargs=dict(weight_norm=True)),
    *(Form(algo, "ParamTanhPolicy", kwargs=HEAD_OPTIONS, algo_kwargs=SDE) for algo in STOCHASTIC),
    *(Form(algo, "ClassicTanhPolicy", kwargs=dict(weight_norm=True), algo_kwargs=SDE) for algo in STOCHASTIC),
    # CrossQ (Batch Renorm in the trunk: the export uses its running statistics, as predict does): no Dict forms
    *(
        form
        for form in (
            *(Form(CrossQ, f"{prefix}{head}Policy", obs) for head in HEADS for prefix, obs in OBS_FORMS[:2]),
            *(Form(CrossQ, f"{head}Policy", algo_kwargs=SDE) for head in HEADS),
            Form(CrossQ, "ParamTanhPolicy", kwargs=HEAD_OPTIONS),
            Form(CrossQ, "MlpPolicy"),
            Form(CrossQ, "MlpPolicy", algo_kwargs=SDE),
        )
        if CrossQ is not None
    ),
    Form(TD3, "MlpPolicy"),
    Form(SAC, "MlpPolicy"),
    Form(SAC, "CnnPolicy", "cnn"),
    Form(SAC, "MlpPolicy", algo_kwargs=SDE),  # gSDE: the mode of its own distribution
    *((Form(TQC, "MlpPolicy"), Form(TQC, "MultiInputPolicy", "dict")) if TQC is not None else ()),
    Form(CAPSTD3, "ParamTanhPolicy"),
    Form(CAPSSAC, "MlpPolicy"),
    Form(CAPSSAC, "ParamTanhPolicy", algo_kwargs=SDE),
    *((Form(CAPSTQC, "ClassicTanhPolicy"),) if CAPSTQC is not None else ()),
]


def has_head(form: Form) -> bool:
    """Whether the form's policy is one of the package's (clipped after the map to the bounds)."""
    return "TanhPolicy" in form.policy


def has_param_head(form: Form) -> bool:
    return "ParamTanh" in form.policy


def make_env(obs: str) -> gym.Env:
    return BoundsEnv(LOW, HIGH) if obs == "mlp" else ImageEnv(dict_obs=obs == "dict")


def build(form: Form, env: Any, seed: int = 0) -> BaseAlgorithm:
    """A tiny model of ``form``, trained for a few gradient steps so that no weight is at its initial value."""
    policy_kwargs: dict[str, Any] = dict(net_arch=[8], **form.kwargs)
    if form.obs == "cnn":
        policy_kwargs["features_extractor_kwargs"] = dict(features_dim=8)
    elif form.obs == "dict":
        policy_kwargs["features_extractor_kwargs"] = dict(cnn_output_dim=8)
    if TQC is not None and issubclass(form.algo, TQC):
        policy_kwargs["n_quantiles"] = 5
    model = form.algo(
        form.policy,
        env,
        policy_kwargs=policy_kwargs,
        learning_rate=1e-4,
        learning_starts=20,
        batch_size=16,
        buffer_size=200,
        seed=seed,
        **form.algo_kwargs,
    )
    model.learn(60)
    return model


def real_observations(model: BaseAlgorithm, n: int) -> Any:
    """``n`` observations collected by running the model in its (vectorised) environment."""
    env = model.get_env()
    assert env is not None
    obs = env.reset()
    collected = [obs]
    for _ in range(n - 1):
        obs, *_ = env.step(model.predict(obs, deterministic=True)[0])
        collected.append(obs)
    if isinstance(obs, dict):
        return {key: np.concatenate([o[key] for o in collected]) for key in obs}
    return np.concatenate(collected)


def random_observations(space: spaces.Space, n: int, seed: int) -> Any:
    """``n`` random observations of ``space``: :func:`images`, and normal vectors scaled by 5 (some saturate)."""
    rng = np.random.default_rng(seed)

    def sample(box: spaces.Box) -> np.ndarray:
        if box.dtype == np.uint8:
            return images(rng, n) if box.shape == IMAGE else images(rng, n).transpose(0, 2, 3, 1)
        return (5 * rng.standard_normal((n, *box.shape))).astype(box.dtype)

    if isinstance(space, spaces.Dict):
        return {key: sample(box) for key, box in space.spaces.items()}  # type: ignore[arg-type]
    assert isinstance(space, spaces.Box)
    return sample(space)


def as_inputs(obs: Any, meta: dict) -> list[np.ndarray]:
    """Observations in the order and names of the exported file's inputs."""
    return [obs if spec["key"] is None else obs[spec["key"]] for spec in meta["inputs"]]


def take(obs: Any, n: int) -> Any:
    return {k: v[:n] for k, v in obs.items()} if isinstance(obs, dict) else obs[:n]


@dataclass
class Exported:
    form: Form
    model: BaseAlgorithm
    onnx: Path
    torchscript: Path
    real: Any
    random: Any


#: Each form's export, made once per test process: the per-form tests and the fresh-process test share them.
_EXPORTED: dict[str, Exported] = {}


def export_form(form: Form, tmp_path_factory: pytest.TempPathFactory) -> Exported:
    """A model of ``form``, exported to ONNX from Python and to TorchScript by the CLI from its saved zip (made
    once per form). A parameterised head is exported with its ``k`` and ``x0`` outputs."""
    if form.id in _EXPORTED:
        return _EXPORTED[form.id]
    folder = tmp_path_factory.mktemp("export")
    model = build(form, make_env(form.obs))
    model.save(folder / "model.zip")
    onnx_path = export_onnx(model, folder / "actor.onnx", activation_params=has_param_head(form))
    ts_path = folder / "actor.pt"
    args = ["export", str(folder / "model.zip"), "--format", "torchscript", "--out", str(ts_path)]
    assert cli_main([*args, *(["--activation-params"] if has_param_head(form) else [])]) == 0
    real = real_observations(model, BATCH)
    rand = random_observations(model.observation_space, BATCH, seed=1)
    _EXPORTED[form.id] = Exported(form, model, onnx_path, ts_path, real, rand)
    return _EXPORTED[form.id]


@pytest.fixture(scope="module", params=MODEL_LIST, ids=lambda form: form.id)
def exported(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Exported:
    """Each form's export (:func:`export_form`)."""
    return export_form(request.param, tmp_path_factory)


@pytest.fixture(scope="module")
def every_exported(tmp_path_factory: pytest.TempPathFactory) -> list[Exported]:
    """Every form's export, in ``MODEL_LIST``'s order."""
    return [export_form(form, tmp_path_factory) for form in MODEL_LIST]


def run_onnx(path: Path, obs: Any) -> np.ndarray:
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    meta = read_metadata(path)
    feeds = {spec["name"]: array for spec, array in zip(meta["inputs"], as_inputs(obs, meta))}
    return session.run(["action"], feeds)[0]


def run_torchscript(path: Path, obs: Any) -> np.ndarray:
    module = th.jit.load(str(path))
    with th.no_grad():
        out = module(*(th.as_tensor(a) for a in as_inputs(obs, read_metadata(path))))
    return (out[0] if isinstance(out, tuple) else out).numpy()


@pytest.mark.parametrize("runner", [run_onnx, run_torchscript], ids=["onnx", "torchscript"])
@pytest.mark.parametrize("which", ["real", "random"])
@pytest.mark.parametrize("batch", [1, BATCH])
def test_exported_equals_predict(exported: Exported, runner: Any, which: str, batch: int) -> None:
    obs = take(getattr(exported, which), batch)
    expected = exported.model.predict(obs, deterministic=True)[0]
    actions = runner(exported.onnx if runner is run_onnx else exported.torchscript, obs)
    assert actions.shape == (batch, 2) and actions.dtype == np.float32
    np.testing.assert_allclose(actions, expected, rtol=0, atol=ATOL)
    # Within the asymmetric bounds, and not a constant map (on the random observations, which span the space:
    # the frames a barely trained model sees can be so alike that its actions differ by less than 1e-3).
    assert np.all(actions >= np.array(LOW, np.float32)) and np.all(actions <= np.array(HIGH, np.float32))
    if batch > 1 and which == "random":
        assert np.ptp(actions, axis=0).max() > 1e-3


def test_metadata(exported: Exported) -> None:
    meta = read_metadata(exported.onnx)
    assert meta["opset"] == ONNX_OPSET
    assert meta["outputs"] == (["action", "k", "x0"] if has_param_head(exported.form) else ["action"])
    assert meta["action_low"] == LOW and meta["action_high"] == HIGH
    assert meta["inputs"][0]["shape"][0] == "batch"
    assert read_metadata(exported.torchscript)["inputs"] == meta["inputs"]
    assert read_metadata(exported.torchscript)["outputs"] == meta["outputs"]
    session = onnxruntime.InferenceSession(str(exported.onnx), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == [spec["name"] for spec in meta["inputs"]]
    assert [o.name for o in session.get_outputs()] == meta["outputs"]
    assert session.get_inputs()[0].shape[0] == "batch"
    # The package's policies clip after the affine map (as their unscale_action does); SB3's do not.
    assert meta["baked_in"]["clip_to_bounds"] is has_head(exported.form)
    assert meta["baked_in"]["unscale_action"] is True


#: Both scripts take a JSON list of [file, job] pairs, the output and the inputs ``.npz``: each file runs on the
#: input sets named ``job/<set>/<i>``, and its outputs are written as ``job/<set>/<j>``.
FRESH_TORCH = """
import json
import sys
import numpy as np
import torch
with open(sys.argv[1]) as listing:
    jobs = json.load(listing)
outputs = {}
with np.load(sys.argv[3]) as sets, torch.no_grad():
    for path, job in jobs:
        module = torch.jit.load(path)
        for name in sorted({key.split("/")[1] for key in sets.files if key.startswith(job + "/")}):
            prefix = f"{job}/{name}/"
            count = sum(key.startswith(prefix) for key in sets.files)
            inputs = [torch.from_numpy(sets[f"{prefix}{i}"]) for i in range(count)]
            out = module(*inputs)
            for j, tensor in enumerate(out if isinstance(out, tuple) else (out,)):
                outputs[f"{prefix}{j}"] = tensor.numpy()
np.savez(sys.argv[2], **outputs)
assert not {"sb3_paramact", "stable_baselines3", "gymnasium", "onnxruntime"} & set(sys.modules), sorted(sys.modules)
"""
FRESH_ONNX = """
import json
import sys
import numpy as np
import onnxruntime
with open(sys.argv[1]) as listing:
    jobs = json.load(listing)
outputs = {}
with np.load(sys.argv[3]) as sets:
    for path, job in jobs:
        session = onnxruntime.InferenceSession(path, providers=["CPUExecutionProvider"])
        for name in sorted({key.split("/")[1] for key in sets.files if key.startswith(job + "/")}):
            feeds = {i.name: sets[f"{job}/{name}/{n}"] for n, i in enumerate(session.get_inputs())}
            for j, array in enumerate(session.run(None, feeds)):
                outputs[f"{job}/{name}/{j}"] = array
np.savez(sys.argv[2], **outputs)
assert not {"sb3_paramact", "stable_baselines3", "gymnasium", "torch"} & set(sys.modules), sorted(sys.modules)
"""

Sets = dict[str, list[np.ndarray]]


def run_fresh(script: str, jobs: dict[str, tuple[Path, Sets]], folder: Path) -> dict[str, Sets]:
    """Run ``script`` in one new Python process on each job's file and named input sets; return each job's outputs
    per set (one process for every file: starting one per file took minutes)."""
    inputs, out, listing = folder / "inputs.npz", folder / "out.npz", folder / "jobs.json"
    arrays = {
        f"{job}/{name}/{i}": array
        for job, (_, sets) in jobs.items()
        for name, values in sets.items()
        for i, array in enumerate(values)
    }
    np.savez(inputs, **arrays)  # type: ignore[arg-type]
    listing.write_text(json.dumps([[str(path), job] for job, (path, _) in jobs.items()]))
    command = [sys.executable, "-c", script, str(listing), str(out), str(inputs)]
    result = subprocess.run(command, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    with np.load(out) as data:
        found: dict[str, Sets] = {}
        for job, (_, sets) in jobs.items():
            found[job] = {}
            for name in sets:
                prefix = f"{job}/{name}/"
                found[job][name] = [data[f"{prefix}{j}"] for j in range(sum(k.startswith(prefix) for k in data.files))]
        return found


def _fresh_failures(exported: Exported, meta: dict[str, Any], got: Sets, observations: dict[str, Any]) -> list[str]:
    """What differs between a file's outputs in the fresh process and ``predict`` (and the head's ``k``, ``x0``)."""
    model, failures = exported.model, []
    for name, obs in observations.items():
        outputs = got[name]
        if len(outputs) != len(meta["outputs"]):
            failures.append(f"{name}: {len(outputs)} outputs, the metadata names {meta['outputs']}")
            continue
        expected = [model.predict(obs, deterministic=True)[0]]
        if has_param_head(exported.form):
            obs_tensor, _ = model.policy.obs_to_tensor(obs)
            with th.no_grad():
                k, x0 = (t.numpy() for t in model.actor.activation_parameters(obs_tensor))
            if name != "one" and not (np.ptp(k) > 1e-4 and np.ptp(x0) > 1e-4):
                failures.append(f"{name}: k and x0 do not vary: the head looks untrained")
            expected += [k, x0]
        for label, value, reference in zip(("action", "k", "x0"), outputs, expected, strict=False):
            if value.shape != reference.shape:
                failures.append(f"{name}: {label} has shape {value.shape}, predict's {reference.shape}")
            elif not np.abs(value - reference).max() <= ATOL:
                failures.append(f"{name}: {label} differs by up to {np.abs(value - reference).max():.2e}")
    return failures


@pytest.mark.parametrize("file_format", ["onnx", "torchscript"])
def test_fresh_process_equals_predict(every_exported: list[Exported], file_format: str, tmp_path: Path) -> None:
    """Every form's file loads alone in a new process (torch only, or onnxruntime only): its action equals
    ``predict``, and its ``k`` and ``x0`` (for a parameterised head) the actor's ``activation_parameters``, at
    batch 1 and N. One process runs every form's file, and the failures are named by form."""
    jobs: dict[str, tuple[Path, Sets]] = {}
    checks: list[tuple[Exported, dict[str, Any], dict[str, Any]]] = []  # each form's export, metadata, observations
    for exported in every_exported:
        path = exported.onnx if file_format == "onnx" else exported.torchscript
        meta = read_metadata(path)
        observations = {"real": exported.real, "random": exported.random, "one": take(exported.random, 1)}
        jobs[exported.form.id] = (path, {name: as_inputs(obs, meta) for name, obs in observations.items()})
        checks.append((exported, meta, observations))
    outputs = run_fresh(FRESH_ONNX if file_format == "onnx" else FRESH_TORCH, jobs, tmp_path)
    failures = {}
    for exported, meta, observations in checks:
        problems = _fresh_failures(exported, meta, outputs[exported.form.id], observations)
        if problems:
            failures[exported.form.id] = problems
    assert len(every_exported) == len(MODEL_LIST) and failures == {}


@pytest.mark.parametrize("obs_kind", ["mlp", "dict"])
def test_vec_normalize_baked_in(obs_kind: str, tmp_path: Path) -> None:
    """With VecNormalize, the exported file on raw observations equals predict on normalised ones."""
    keys = ["vec"] if obs_kind == "dict" else None
    venv = VecNormalize(DummyVecEnv([lambda: make_env(obs_kind)]), norm_obs_keys=keys, clip_obs=2.0)
    prefix = "" if obs_kind == "mlp" else "MultiInput"
    model = build(Form(TD3, f"{prefix}ParamTanhPolicy", obs_kind), venv)
    raw = random_observations(model.observation_space, BATCH, seed=3)
    stats = venv.obs_rms["vec"] if keys else venv.obs_rms
    assert np.all(stats.var != 1.0)  # statistics were collected
    expected = model.predict(venv.normalize_obs(raw), deterministic=True)[0]
    venv.save(tmp_path / "vecnormalize.pkl")
    model.save(tmp_path / "model.zip")
    args = ["export", str(tmp_path / "model.zip"), "--vecnormalize", str(tmp_path / "vecnormalize.pkl")]
    assert cli_main([*args, "--format", "onnx", "--out", str(tmp_path / "a.onnx")]) == 0
    ts_path = export_torchscript(model, tmp_path / "a.pt", vec_normalize=venv)
    for actions in (run_onnx(tmp_path / "a.onnx", raw), run_torchscript(ts_path, raw)):
        np.testing.assert_allclose(actions, expected, rtol=0, atol=ATOL)
        # The statistics matter: without them the action differs.
        assert np.abs(actions - model.predict(raw, deterministic=True)[0]).max() > 1e-3
    assert read_metadata(ts_path)["baked_in"]["vec_normalize_clip_obs"] == 2.0


@pytest.mark.parametrize("dict_obs", [False, True], ids=["image", "dict"])
def test_channels_last_images(dict_obs: bool, tmp_path: Path) -> None:
    """An env with (H, W, C) images: the file takes them as the env gives them, as predict does."""
    env = ImageEnv(dict_obs=dict_obs, channels_last=True)
    form = Form(TD3, "MultiInputParamTanhPolicy" if dict_obs else "CnnParamTanhPolicy", "dict" if dict_obs else "cnn")
    model = build(form, env)
    image_space = model.observation_space["image"] if dict_obs else model.observation_space
    assert image_space.shape == IMAGE  # SB3 transposed the env's images for the policy
    raw = random_observations(env.observation_space, BATCH, seed=4)
    assert (raw["image"] if dict_obs else raw).shape == (BATCH, 36, 36, 1)
    expected = model.predict(raw, deterministic=True)[0]
    onnx_path = export_onnx(model, tmp_path / "a.onnx", channels_last=True)
    ts_path = export_torchscript(model, tmp_path / "a.pt", channels_last=True)
    for actions in (run_onnx(onnx_path, raw), run_torchscript(ts_path, raw)):
        np.testing.assert_allclose(actions, expected, rtol=0, atol=ATOL)
    meta = read_metadata(onnx_path)
    assert meta["inputs"][0]["shape"] == ["batch", 36, 36, 1] and meta["inputs"][0]["channels_last"]
    # Without the option the file takes the policy's own layout.
    assert read_metadata(export_onnx(model, tmp_path / "b.onnx"))["inputs"][0]["shape"] == ["batch", *IMAGE]


def test_cli_channels_last(tmp_path: Path) -> None:
    """``export --channels-last`` on the command line: the file takes the env's (H, W, C) images."""
    env = ImageEnv(channels_last=True)
    model = build(Form(SAC, "CnnParamTanhPolicy", "cnn"), env)
    model.save(tmp_path / "m.zip")
    args = ["export", str(tmp_path / "m.zip"), "--format", "onnx", "--out", str(tmp_path / "a.onnx")]
    assert cli_main([*args, "--channels-last"]) == 0
    assert read_metadata(tmp_path / "a.onnx")["inputs"][0]["shape"] == ["batch", 36, 36, 1]
    raw = random_observations(env.observation_space, BATCH, seed=4)
    expected = model.predict(raw, deterministic=True)[0]
    np.testing.assert_allclose(run_onnx(tmp_path / "a.onnx", raw), expected, rtol=0, atol=ATOL)


class HalfActor(ParamTanhActor):
    """States a deterministic action that is not what ``predict`` does: the check must catch it."""

    def deterministic_action(self, obs: th.Tensor) -> th.Tensor:
        return 0.5 * self(obs)


class HalfPolicy(ParamTanhPolicy):
    actor_class = HalfActor


class SelfActor(ParamTanhActor):
    """States its deterministic action correctly, through the extension point."""

    def deterministic_action(self, obs: th.Tensor) -> th.Tensor:
        return self(obs)


class SelfPolicy(ParamTanhPolicy):
    actor_class = SelfActor


@pytest.mark.parametrize("export", [export_onnx, export_torchscript])
def test_check_catches_a_wrong_graph_and_deletes_the_file(export: Any, tmp_path: Path) -> None:
    model = TD3(HalfPolicy, BoundsEnv(LOW, HIGH), policy_kwargs=dict(net_arch=[8]))
    with pytest.raises(RuntimeError, match=r"file's 'action' differs from the model's by .* so it was deleted"):
        export(model, tmp_path / "a.file")
    assert not (tmp_path / "a.file").exists()
    unchecked = export(model, tmp_path / "b.file", check=False)  # what the check refused, for the record
    assert unchecked.exists()
    good = TD3(SelfPolicy, BoundsEnv(LOW, HIGH), policy_kwargs=dict(net_arch=[8]))
    obs = random_observations(good.observation_space, BATCH, seed=5)
    runner = run_onnx if export is export_onnx else run_torchscript
    actions = runner(export(good, tmp_path / "c.file"), obs)
    np.testing.assert_allclose(actions, good.predict(obs, deterministic=True)[0], rtol=0, atol=ATOL)


class TemperedSACActor(SACActor):
    """A SAC actor that squashes its own way: the exporter cannot know how, and must say so."""

    def forward(self, obs: th.Tensor, deterministic: bool = False) -> th.Tensor:
        return 0.5 * super().forward(obs, deterministic)


class TemperedSACPolicy(SACPolicy):
    def make_actor(self, features_extractor: Any = None) -> SACActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return TemperedSACActor(**actor_kwargs).to(self.device)


def test_unknown_deterministic_path_is_refused() -> None:
    model = SAC(TemperedSACPolicy, BoundsEnv(LOW, HIGH), policy_kwargs=dict(net_arch=[8]))
    with pytest.raises(TypeError, match="give the actor a deterministic_action"):
        DeployedActor(model.policy)


def test_read_metadata_of_a_foreign_file(tmp_path: Path) -> None:
    path = tmp_path / "plain.pt"
    th.jit.save(th.jit.script(th.nn.Linear(2, 2)), str(path))
    with pytest.raises(ValueError, match="has no 'sb3_paramact' description"):
        read_metadata(path)


def test_activation_params_need_a_param_head() -> None:
    model = TD3("ClassicTanhPolicy", BoundsEnv(LOW, HIGH), policy_kwargs=dict(net_arch=[8]))
    with pytest.raises(ValueError, match="activation_params=True needs an actor with a parameterised head"):
        DeployedActor(model.policy, activation_params=True)


def test_wrong_vec_normalize_is_rejected() -> None:
    model = TD3("ParamTanhPolicy", BoundsEnv(LOW, HIGH), policy_kwargs=dict(net_arch=[8]))
    other = VecNormalize(DummyVecEnv([lambda: gym.make("MountainCarContinuous-v0")]))
    with pytest.raises(ValueError, match="not the VecNormalize of this model"):
        DeployedActor(model.policy, vec_normalize=other)


def test_unsupported_model_is_rejected() -> None:
    with pytest.raises(TypeError, match="model must be an SB3 model"):
        export_onnx("model.zip", "a.onnx")  # type: ignore[arg-type]


def _bad_files(folder: Path) -> dict[str, tuple[Path, str]]:
    """Bad model files and the message each must produce."""
    text = folder / "notes.zip"
    text.write_text("not a model")
    no_data = folder / "nodata.zip"
    with zipfile.ZipFile(no_data, "w") as archive:
        archive.writestr("policy.pth", b"")
    garbage = folder / "garbage.zip"
    with zipfile.ZipFile(garbage, "w") as archive:
        archive.writestr("data", b"\x00{not json")
    ppo = folder / "ppo.zip"
    PPO("MlpPolicy", "Pendulum-v1", n_steps=8, batch_size=8, policy_kwargs=dict(net_arch=[8])).save(ppo)
    truncated = folder / "truncated.zip"
    model = TD3("ParamTanhPolicy", BoundsEnv(LOW, HIGH), policy_kwargs=dict(net_arch=[8]))
    model.save(folder / "good.zip")
    data = (folder / "good.zip").read_bytes()
    # Flip bytes inside the compressed 'data' entry: the zip's directory is intact but the entry is corrupt.
    start = data.index(b"data") + 40
    truncated.write_bytes(data[:start] + bytes(b ^ 0xFF for b in data[start : start + 64]) + data[start + 64 :])
    return {
        "missing": (folder / "missing.zip", "does not exist"),
        "text": (text, "is not a zip file"),
        "no data": (no_data, "has no 'data' entry"),
        "garbage": (garbage, "is a corrupt SB3 model file"),
        "corrupt": (truncated, r"its member .data. cannot be read \(Bad CRC-32"),
        "ppo": (ppo, r"ActorCriticPolicy cannot be exported: export supports subclasses of TD3Policy, SACPolicy"),
    }


def test_bad_files_give_clear_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for name, (path, message) in _bad_files(tmp_path).items():
        code = cli_main(["export", str(path), "--format", "onnx", "--out", str(tmp_path / "a.onnx")])
        err = capsys.readouterr().err
        assert code == 1, name
        assert err.startswith("sb3-paramact export: error: "), (name, err)
        assert re.search(message, err), (name, err)
    assert not (tmp_path / "a.onnx").exists()


def test_cli_rejects_bad_arguments(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        cli_main(["export", "m.zip", "--format", "tflite", "--out", "a"])
    assert info.value.code == 2 and "invalid choice: 'tflite'" in capsys.readouterr().err
    model = TD3("ParamTanhPolicy", BoundsEnv(LOW, HIGH), policy_kwargs=dict(net_arch=[8]))
    model.save(tmp_path / "m.zip")
    code = cli_main(["export", str(tmp_path / "m.zip"), "--format", "onnx", "--out", "a.onnx", "--algo", "ppo"])
    assert code == 1 and "algo must be one of ['crossq', 'ddpg', 'sac', 'td3', 'tqc']" in capsys.readouterr().err


def test_cli_bad_arguments_give_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A folder as ``--out`` and an unknown ``--safe-env``: argparse's one line and exit code 2."""
    TD3("ParamTanhPolicy", BoundsEnv(LOW, HIGH), policy_kwargs=dict(net_arch=[8])).save(tmp_path / "m.zip")
    args = ["export", str(tmp_path / "m.zip"), "--format", "onnx"]
    cases = {
        "folder": ([*args, "--out", str(tmp_path)], rf"--out '{re.escape(str(tmp_path))}' is a folder; give the file"),
        "env": (
            [*args, "--out", str(tmp_path / "a.onnx"), "--algo", "td3", "--safe-env", "Pendlum-v1"],
            r"--safe-env 'Pendlum-v1' is not a registered gymnasium environment id \(.*Did you mean: `Pendulum`",
        ),
    }
    for name, (argv, message) in cases.items():
        with pytest.raises(SystemExit) as info:
            cli_main(argv)
        err = capsys.readouterr().err
        assert info.value.code == 2, name
        assert re.search(message, err.splitlines()[-1]), (name, err)
        assert "Traceback" not in err, name


def _with_refused_weights(source: Path, target: Path) -> Path:
    """A copy of the SB3 file ``source`` whose ``policy.pth`` holds an object ``weights_only`` refuses."""
    import argparse
    import io

    buffer = io.BytesIO()
    th.save({"x": argparse.Namespace(a=1)}, buffer)
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w") as dst:
        for name in src.namelist():
            dst.writestr(name, buffer.getvalue() if name == "policy.pth" else src.read(name))
    return target


def test_cli_bad_models_give_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Weights that ``torch.load(weights_only=True)`` refuses, and a file of another algorithm than ``--algo``
    (with and without ``--safe-env``): one line naming the problem, exit code 1."""
    TD3("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8])).save(tmp_path / "td3.zip")
    SAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8])).save(tmp_path / "sac.zip")
    refused = str(_with_refused_weights(tmp_path / "td3.zip", tmp_path / "refused.zip"))
    sac, td3 = str(tmp_path / "sac.zip"), str(tmp_path / "td3.zip")
    safe = ["--safe-env", "Pendulum-v1"]
    weights = r"torch.load\(weights_only=True\) refuses .*: .*hold.* more than tensors \(.*argparse.Namespace"
    cases = {
        "weights": ([refused], weights),
        "weights, safe": ([refused, "--algo", "td3", *safe], weights),
        "sac as td3": (
            [sac, "--algo", "td3"],
            r"'.*sac.zip' holds a sac model \(policy .*SACPolicy\), not a td3 model",
        ),
        "sac as td3, safe": ([sac, "--algo", "td3", *safe], "holds a sac model .*not a td3 model: use --algo sac"),
        "td3 as sac": ([td3, "--algo", "sac"], "holds a td3 or ddpg model .*not a sac model: use --algo td3 or ddpg"),
        **({"td3 as tqc": ([td3, "--algo", "tqc"], "holds a td3 or ddpg model")} if TQC is not None else {}),
    }
    for name, (argv, message) in cases.items():
        code = cli_main(["export", *argv, "--format", "onnx", "--out", str(tmp_path / "a.onnx")])
        err = capsys.readouterr().err
        assert code == 1, (name, err)
        assert err.startswith("sb3-paramact export: error: ") and err.count("\n") == 1, (name, err)
        assert re.search(message, err), (name, err)
    assert not (tmp_path / "a.onnx").exists()
    with pytest.raises(ValueError, match="holds a sac model"):  # the Python API says the same
        load_model(sac, algo="ddpg")


def test_cli_safe_load(tmp_path: Path) -> None:
    """``--safe-env`` loads without unpickling; the file equals the original model's predict."""
    model = build(Form(TD3, "ParamTanhPolicy"), gym.make("Pendulum-v1"))
    model.save(tmp_path / "m.zip")
    args = ["export", str(tmp_path / "m.zip"), "--format", "onnx", "--out", str(tmp_path / "a.onnx")]
    assert cli_main([*args, "--algo", "td3", "--safe-env", "Pendulum-v1"]) == 0
    obs = random_observations(model.observation_space, BATCH, seed=6)
    np.testing.assert_allclose(
        run_onnx(tmp_path / "a.onnx", obs), model.predict(obs, deterministic=True)[0], rtol=0, atol=ATOL
    )
    with pytest.raises(ValueError, match="safe_env needs algo"):
        load_model(tmp_path / "m.zip", safe_env="Pendulum-v1")
    code = cli_main([*args, "--algo", "td3", "--safe-env", "Pendulum-v1", "--vecnormalize", "v.pkl"])
    assert code == 1  # a VecNormalize file is read without unpickling, so it may go with --safe-env


def test_cli_reports_what_it_wrote(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    model = DDPG("ParamTanhPolicy", BoundsEnv(LOW, HIGH), policy_kwargs=dict(net_arch=[8]))
    model.save(tmp_path / "m.zip")
    out = tmp_path / "sub" / "actor.bin"  # any name: read_metadata tells the formats apart by content
    args = ["export", str(tmp_path / "m.zip"), "--format", "onnx", "--out", str(out), "--activation-params"]
    assert cli_main(args) == 0
    printed = capsys.readouterr().out
    assert f"wrote {out} (onnx, opset {ONNX_OPSET}; inputs: obs ('batch', 3) float32; outputs: action, k, x0" in printed
    assert json.loads(json.dumps(read_metadata(out)))["policy_class"] == "sb3_paramact.td3.policies.ParamTanhPolicy"


def test_example_runs(tmp_path: Path) -> None:
    """``examples/export_to_device.py`` as a user types it (tiny settings)."""
    example = Path(__file__).resolve().parents[1] / "examples" / "export_to_device.py"
    args = ["--steps", "300", "--learning-starts", "200", "--net-arch", "8", "--out", str(tmp_path / "a.onnx")]
    result = subprocess.run([sys.executable, str(example), *args], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "episode reward on the exported actor" in result.stdout
    worst = float(result.stdout.split("largest difference from model.predict: ")[1].split()[0])
    assert worst <= ATOL
