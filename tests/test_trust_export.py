"""``sb3-paramact export`` trusts no file it reads or writes (issue #48): hostile VecNormalize pickles run nothing,
an output that is an input is refused, Ctrl-C leaves no file and no traceback, options that would do nothing and
broken weights are refused, each in one line."""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime
import pytest
import torch as th
from stable_baselines3 import TD3
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact.cli import main as cli_main
from sb3_paramact.export import export_onnx, load_vec_normalize, read_metadata

ATOL = 1e-5


def tiny_model(path: Path) -> TD3:
    model = TD3("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), seed=0)
    model.save(path)
    return model


def export_command(*args: str | Path) -> list[str]:
    """``sb3-paramact export ARGS`` as a user runs it."""
    return [sys.executable, "-m", "sb3_paramact", "export", *map(str, args)]


def run_export(*args: str | Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(export_command(*args), capture_output=True, text=True, timeout=300, env=env)


def last_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    return stderr.strip().splitlines()[-1]


class Marker:
    """Unpickled, it would create the file ``path``."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Callable[..., Any], tuple[str]]:
        return os.system, (f"touch {self.path}",)


def saved_vec_normalize(path: Path, **kwargs: Any) -> VecNormalize:
    """An SB3 ``VecNormalize`` with collected statistics and seeded spaces (numpy generators in the pickle)."""
    venv = VecNormalize(make_vec_env("Pendulum-v1", n_envs=2, seed=1), **kwargs)
    venv.reset()
    for _ in range(20):
        venv.step(np.stack([venv.action_space.sample() for _ in range(2)]))
    venv.save(path)
    return venv


def test_hostile_vecnormalize_runs_nothing(tmp_path: Path) -> None:
    """A pickle whose ``__reduce__`` runs a command, alone or inside a real VecNormalize: refused, not run."""
    tiny_model(tmp_path / "m.zip")
    marker = tmp_path / "marker"
    with (tmp_path / "alone.pkl").open("wb") as file:
        pickle.dump(Marker(marker), file)
    venv = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1))
    venv.extra = Marker(marker)  # type: ignore[attr-defined]
    venv.save(tmp_path / "inside.pkl")
    for name in ("alone.pkl", "inside.pkl"):
        result = run_export(
            tmp_path / "m.zip", "--format", "onnx", "--out", tmp_path / "a.onnx", "--vecnormalize", tmp_path / name
        )
        assert not marker.exists(), name
        assert result.returncode == 1, (name, result.stderr)
        line = last_line(result.stderr)
        assert line.startswith("sb3-paramact export: error: ") and result.stderr.count("\n") == 1, result.stderr
        assert f"{name}' is not a saved VecNormalize (nothing in it was run)" in line and "posix.system" in line, line
    assert not (tmp_path / "a.onnx").exists()


def test_real_vecnormalize_exports_with_the_same_normalisation(tmp_path: Path) -> None:
    """A VecNormalize saved by SB3 exports as before: the file on raw observations equals predict on normalised ones."""
    model = tiny_model(tmp_path / "m.zip")
    saved_vec_normalize(tmp_path / "vn.pkl", clip_obs=2.0)
    with (tmp_path / "vn.pkl").open("rb") as file:
        trusted = pickle.load(file)  # what export read before: the whole pickle
    result = run_export(
        tmp_path / "m.zip", "--format", "onnx", "--out", tmp_path / "a.onnx", "--vecnormalize", tmp_path / "vn.pkl"
    )
    assert result.returncode == 0, result.stderr
    raw = np.random.default_rng(0).normal(0, 3, (7, 3)).astype(np.float32)
    session = onnxruntime.InferenceSession(str(tmp_path / "a.onnx"), providers=["CPUExecutionProvider"])
    got = session.run(["action"], {"obs": raw})[0]
    expected = model.predict(trusted.normalize_obs(raw), deterministic=True)[0]
    np.testing.assert_allclose(got, expected, rtol=0, atol=ATOL)
    assert np.abs(got - model.predict(raw, deterministic=True)[0]).max() > 1e-3  # the statistics are baked in
    baked = read_metadata(tmp_path / "a.onnx")["baked_in"]
    assert baked["vec_normalize_clip_obs"] == 2.0 and baked["vec_normalize_epsilon"] == trusted.epsilon


@pytest.mark.parametrize("protocol", [pickle.DEFAULT_PROTOCOL, 5])
def test_safe_reader_equals_pickle(protocol: int, tmp_path: Path) -> None:
    """The restricted reader gives the statistics and settings that unpickling gives (protocol 5: Python 3.14's)."""
    venv = saved_vec_normalize(tmp_path / "vn.pkl", clip_obs=3.0, epsilon=1e-6)
    with (tmp_path / "vn.pkl").open("wb") as file:
        pickle.dump(venv, file, protocol=protocol)
    read = load_vec_normalize(tmp_path / "vn.pkl")
    for field in ("mean", "var"):
        np.testing.assert_array_equal(getattr(read.obs_rms, field), getattr(venv.obs_rms, field))
        np.testing.assert_array_equal(getattr(read.ret_rms, field), getattr(venv.ret_rms, field))
    assert (read.clip_obs, read.epsilon, read.norm_obs, read.norm_obs_keys) == (3.0, 1e-6, True, None)
    raw = np.random.default_rng(1).normal(0, 3, (5, 3))
    np.testing.assert_array_equal(read.normalize_obs(raw), venv.normalize_obs(raw))


def test_safe_reader_refuses_bad_statistics(tmp_path: Path) -> None:
    """Statistics that are not finite float arrays are named, not baked in."""
    venv = saved_vec_normalize(tmp_path / "vn.pkl")
    venv.obs_rms.var[1] = np.nan
    venv.save(tmp_path / "nan.pkl")
    with pytest.raises(ValueError, match=r"nan.pkl' is not a saved VecNormalize .*obs_rms.var holds non-finite"):
        load_vec_normalize(tmp_path / "nan.pkl")
    with (tmp_path / "list.pkl").open("wb") as file:
        pickle.dump([1, 2], file)
    with pytest.raises(ValueError, match=r"its content is a list, not a saved VecNormalize"):
        load_vec_normalize(tmp_path / "list.pkl")


def test_out_that_is_an_input_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``--out`` naming the model (directly, through a symlink or hard link) or the VecNormalize file: exit 2."""
    tiny_model(tmp_path / "m.zip")
    saved_vec_normalize(tmp_path / "vn.pkl")
    before = {name: (tmp_path / name).read_bytes() for name in ("m.zip", "vn.pkl")}
    os.link(tmp_path / "m.zip", tmp_path / "hard.zip")
    os.symlink(tmp_path / "m.zip", tmp_path / "soft.zip")
    monkeypatch.chdir(tmp_path)
    result = run_export("m.zip", "--format", "onnx", "--out", "m.zip")  # as typed in the issue
    assert result.returncode == 2, result.stderr
    assert last_line(result.stderr) == (
        "sb3-paramact export: error: --out 'm.zip' is the model file 'm.zip', an input: give another file to write; "
        "see 'sb3-paramact export --help'"
    )
    cases = {
        "hard.zip": "the model",
        "soft.zip": "the model",
        f"{tmp_path}/./m.zip": "the model",
        "vn.pkl": "the --vecnormalize",
    }
    for out, which in cases.items():
        with pytest.raises(SystemExit) as info:
            cli_main(["export", "m.zip", "--format", "torchscript", "--out", out, "--vecnormalize", "vn.pkl"])
        assert info.value.code == 2, out
        assert f"--out {out!r} is {which} file" in last_line(capsys.readouterr().err), out
    assert before == {name: (tmp_path / name).read_bytes() for name in before}


def _ctrl_c_on() -> None:
    """In the child, before it runs: SIGINT as a terminal gives it, also where this test runs as a background job
    (whose SIGINT its shell ignores, and a child inherits that)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _wait_for(process: subprocess.Popen[str], ready: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + 240
    while not ready():
        assert process.poll() is None, f"export ended before {what}: {process.communicate()}"
        assert time.monotonic() < deadline, f"export never reached {what}"
        time.sleep(0.01)


def _maps_hold(pid: int, library: str) -> Callable[[], bool]:
    def ready() -> bool:
        try:
            return library in Path(f"/proc/{pid}/maps").read_text()
        except OSError:
            return False

    return ready


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize(
    "moment, stop", [("exporting", signal.SIGINT), ("writing", signal.SIGINT), ("writing", signal.SIGTERM)]
)
def test_stop_signal_prints_one_line_and_leaves_no_file(moment: str, stop: signal.Signals, tmp_path: Path) -> None:
    """Ctrl-C (or kill) while the graph is exported, or while its temporary file is written and checked: exit
    128 + signal, one line, no partial file, an older file at --out kept as it was."""
    tiny_model(tmp_path / "m.zip")
    out = tmp_path / "out" / "a.onnx"
    out.parent.mkdir()
    out.write_bytes(b"older")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    argv = export_command(tmp_path / "m.zip", "--format", "onnx", "--out", out)
    process = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, preexec_fn=_ctrl_c_on
    )
    try:
        if moment == "exporting":  # onnx is imported once the model is loaded and the export begins
            _wait_for(process, _maps_hold(process.pid, "onnx_cpp2py_export"), "the ONNX export")
        else:
            _wait_for(process, lambda: len(list(out.parent.iterdir())) > 1, "its temporary file")
        process.send_signal(stop)
        stdout, stderr = process.communicate(timeout=120)
    finally:
        process.kill()
    assert process.returncode == 128 + stop, stderr
    assert "Traceback" not in stderr and stderr.count("\n") == 1, stderr
    assert stderr.strip() == f"sb3-paramact export: interrupted ({stop.name}): nothing written to {out}"
    assert stdout == "" and [p.name for p in out.parent.iterdir()] == ["a.onnx"] and out.read_bytes() == b"older"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("launch", ["module", "script"])
def test_stop_while_importing_prints_one_line(launch: str, tmp_path: Path) -> None:
    """Ctrl-C while the command still imports torch and SB3 (before any code of ``export`` runs): exit 130 and one
    line, no traceback, for ``python -m sb3_paramact`` and for the console script alike."""
    tiny_model(tmp_path / "m.zip")
    argv = export_command(tmp_path / "m.zip", "--format", "onnx", "--out", tmp_path / "a.onnx")
    if launch == "script":
        script = Path(sys.executable).with_name("sb3-paramact")
        if not script.is_file():
            pytest.skip("the console script is not installed beside this Python")
        argv = [str(script), *argv[3:]]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, preexec_fn=_ctrl_c_on
    )
    try:
        _wait_for(process, _maps_hold(process.pid, "libtorch_cpu"), "torch's import")
        process.send_signal(signal.SIGINT)
        stdout, stderr = process.communicate(timeout=120)
    finally:
        process.kill()
    assert process.returncode == 128 + signal.SIGINT, stderr
    assert stderr == "sb3-paramact: interrupted while starting; nothing was done\n" and stdout == ""
    assert not (tmp_path / "a.onnx").exists()


def test_importing_the_package_leaves_ctrl_c_alone() -> None:
    """A script that imports the package keeps Python's own Ctrl-C (a ``KeyboardInterrupt``)."""
    code = "import signal, sb3_paramact; print(signal.getsignal(signal.SIGINT) is signal.default_int_handler)"
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, preexec_fn=_ctrl_c_on
    )
    assert result.stdout.strip() == "True", result.stderr


def test_the_command_gives_ctrl_c_back_once_started() -> None:
    """Once the command's module is imported, Ctrl-C is Python's again (each command handles it)."""
    from sb3_paramact import _starting, cli

    old = signal.signal(signal.SIGINT, _starting._exit_interrupted)
    try:
        assert cli.main(["hyperparams", "--help"]) == 0
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    except SystemExit as stop:  # argparse's --help
        assert stop.code == 0 and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, old)


def test_channels_last_without_images_is_refused(tmp_path: Path) -> None:
    """``--channels-last`` on a vector-observation model would do nothing: one line naming it, exit 2."""
    model = tiny_model(tmp_path / "m.zip")
    result = run_export(tmp_path / "m.zip", "--format", "onnx", "--out", tmp_path / "a.onnx", "--channels-last")
    assert result.returncode == 2, result.stderr
    line = last_line(result.stderr)
    assert line.startswith("sb3-paramact export: error: --channels-last applies to image observations only"), line
    assert "this model observes Box(" in line and not (tmp_path / "a.onnx").exists()
    with pytest.raises(ValueError, match=r"channels_last=True applies to image observations only"):
        export_onnx(model, tmp_path / "a.onnx", channels_last=True)


def test_non_finite_weights_are_refused(tmp_path: Path) -> None:
    """All-NaN weights (CLI) and one inf (API, also without the check): one line naming the tensor, no file."""
    model = tiny_model(tmp_path / "m.zip")
    with th.no_grad():
        for parameter in model.policy.parameters():
            parameter.fill_(float("nan"))
    model.save(tmp_path / "nan.zip")
    result = run_export(tmp_path / "nan.zip", "--format", "onnx", "--out", tmp_path / "a.onnx", "--no-check")
    assert result.returncode == 1, result.stderr
    line = last_line(result.stderr)
    assert result.stderr.count("\n") == 1 and "please report" not in line, line
    assert "cannot export a model with non-finite weights: actor.mu.0.weight holds 24 NaN or inf values of 24" in line
    model = tiny_model(tmp_path / "m.zip")
    with th.no_grad():
        model.policy.actor.mu[2].weight[0, 1] = float("inf")
    for check in (True, False):
        with pytest.raises(ValueError, match=r"actor\.mu\.2\.weight holds 1 NaN or inf values of 8 \("):
            export_onnx(model, tmp_path / "a.onnx", check=check)
    assert not (tmp_path / "a.onnx").exists()


def test_a_data_member_past_the_limit_is_refused_before_it_inflates(tmp_path: Path) -> None:
    from sb3_paramact.export.loading import load_model

    bomb = tmp_path / "bomb.zip"
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("data", b" " * (64 * 2**20))  # 64 MiB of spaces, a few tens of KB compressed
    assert bomb.stat().st_size < 2**20
    with pytest.raises(ValueError, match="max_data_bytes"):
        load_model(bomb, algo="td3", safe_env="Pendulum-v1")
