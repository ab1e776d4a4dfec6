"""rl-zoo3 from the command line, as a user types it, with the packaged registry (tiny budgets).

The four training runs (DDPG/TD3 x ParamTanh/ClassicTanh), and one SAC and one TQC run, start together in
one fixture; the tests then check their exit codes, saved models, TensorBoard tags, and run ``enjoy`` and
the plots on them.
"""

from __future__ import annotations

import importlib.util
import os
import pickle
import subprocess
import sys
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml
from sb3_contrib import TQC, CrossQ
from stable_baselines3 import DDPG, SAC, TD3
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_paramact import ClassicTanhPolicy, ParamTanhPolicy, ParamTanhSACPolicy
from sb3_paramact.crossq.policies import ParamTanhCrossQPolicy
from sb3_paramact.heads.options import HEAD_VARIANTS
from sb3_paramact.tqc.policies import ClassicTanhTQCPolicy
from sb3_paramact.zoo.hyperparams_command import main as hyperparams_main
from sb3_paramact.zoo.registry import hyperparams_dir, hyperparams_file, load_hyperparams
from sb3_paramact.zoo.settings import KNOWN_ALGOS

ENV_ID = "Pendulum-v1"
ALGOS = {"ddpg": DDPG, "td3": TD3}
POLICIES = {"param": ParamTanhPolicy, "classic": ClassicTanhPolicy}
# SAC and TQC: one run each (rl-zoo3's tuned settings; the registry's paper settings are DDPG/TD3's).
STOCHASTIC_RUNS = {
    ("sac", "param"): (SAC, ParamTanhSACPolicy),
    ("tqc", "classic"): (TQC, ClassicTanhTQCPolicy),
    ("crossq", "param"): (CrossQ, ParamTanhCrossQPolicy),
}
CALLBACK = "sb3_paramact.callbacks.ParamActivationCallback"
REPO = Path(__file__).resolve().parent.parent
RUNS = [(algo, variant) for algo in ALGOS for variant in HEAD_VARIANTS]  # ddpg, td3
ENV = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
TIMEOUT = 240
# rl-zoo3's own algorithms; CAPS runs through `sb3-paramact zoo` (test_caps_zoo.py)
ZOO_ALGOS = ("ddpg", "td3", "sac", "tqc", "crossq")


@dataclass
class ZooRun:
    """One finished ``rl_zoo3.train`` process and where it wrote."""

    algo: str
    variant: str
    log_folder: Path
    tensorboard: Path
    result: subprocess.CompletedProcess[str]

    @property
    def run_folder(self) -> Path:
        return self.log_folder / self.algo / f"{ENV_ID}_1"


class _ZooConfigLoader(yaml.SafeLoader):
    """Safe loader that also reads the ``OrderedDict`` rl-zoo3 dumps into ``config.yml``."""


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.SequenceNode) -> dict:
    [pairs] = loader.construct_sequence(node, deep=True)
    return dict(pairs)


_ZooConfigLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict", _ordered_dict)


def _run(args: list[str], cwd: Path, timeout: float = TIMEOUT) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=timeout, check=False)


def _explain(result: subprocess.CompletedProcess[str]) -> str:
    return f"exit code {result.returncode}\n--- stdout\n{result.stdout[-3000:]}\n--- stderr\n{result.stderr[-3000:]}"


def _conf_files(cwd: Path) -> dict[str, str]:
    """The registry paths as a user gets them: ``sb3-paramact hyperparams ddpg td3``."""
    result = _run([sys.executable, "-m", "sb3_paramact.cli", "hyperparams", *ZOO_ALGOS], cwd)
    assert result.returncode == 0, _explain(result)
    return dict(zip(ZOO_ALGOS, result.stdout.split()))


def _tiny_callback(algo: str) -> str:
    """The registry's callback entry (its actuator names) with log and figure frequencies that fit 300 steps."""
    [entry] = load_hyperparams(algo, ENV_ID)["callback"]
    kwargs = {**entry[CALLBACK], "log_freq": 100, "figure_freq": 300}
    return repr([{CALLBACK: kwargs}])


def _train_args(algo: str, variant: str, conf_file: str, log_folder: Path, tensorboard: Path) -> list[str]:
    params = [
        "learning_starts:50",
        "buffer_size:1000",
        "batch_size:64",
        'policy_kwargs:"dict(net_arch=[8])"',
        f"callback:{_tiny_callback(algo)}",
    ]
    if variant == "classic":
        params.append(f"policy:'{HEAD_VARIANTS['classic']}'")  # the one switch of the README
    # python -m rl_zoo3.train --algo ddpg --env Pendulum-v1 --conf-file <registry> --gym-packages sb3_paramact -tb <dir>
    return [
        *(sys.executable, "-m", "rl_zoo3.train", "--algo", algo, "--env", ENV_ID),
        *("--conf-file", conf_file, "--gym-packages", "sb3_paramact", "-tb", str(tensorboard)),
        *("-f", str(log_folder), "-n", "300", "--seed", "0", "--eval-freq", "150", "--eval-episodes", "2"),
        *("-params", *params),
    ]


@pytest.fixture(scope="module")
def zoo_runs(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[tuple[str, str], ZooRun]]:
    root = tmp_path_factory.mktemp("zoo")
    processes = {}
    conf_files = _conf_files(root)
    for algo, variant in [*RUNS, *STOCHASTIC_RUNS]:
        # One log folder per variant, as for a comparison: logs_param/ddpg/..., logs_classic/ddpg/...
        log_folder, tensorboard = root / f"logs_{variant}", root / f"tb_{variant}"
        args = _train_args(algo, variant, conf_files[algo], log_folder, tensorboard)
        process = subprocess.Popen(args, cwd=root, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        processes[algo, variant] = (process, args, log_folder, tensorboard)
    runs = {}
    for (algo, variant), (process, args, log_folder, tensorboard) in processes.items():
        try:
            stdout, stderr = process.communicate(timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            process.kill()
            stdout, stderr = process.communicate()
        result = subprocess.CompletedProcess(args, process.returncode, stdout, stderr)
        runs[algo, variant] = ZooRun(algo, variant, log_folder, tensorboard, result)
    yield runs


@pytest.mark.parametrize(("algo", "variant"), RUNS)
def test_train_saves_the_model_of_the_variant(zoo_runs: dict[tuple[str, str], ZooRun], algo: str, variant: str) -> None:
    run = zoo_runs[algo, variant]
    assert run.result.returncode == 0, _explain(run.result)
    model_path = run.run_folder / f"{ENV_ID}.zip"
    assert model_path.is_file(), sorted(p.name for p in run.run_folder.iterdir())
    model = ALGOS[algo].load(model_path, device="cpu")
    assert type(model.policy) is POLICIES[variant]
    assert model.num_timesteps == 300
    # The registry's settings reached the model; the -params overrides too.
    assert (model.gamma, model.tau, model.lr_schedule(1.0)) == (0.99, 0.005, 1e-3)
    assert (model.learning_starts, model.buffer_size, model.batch_size) == (50, 1000, 64)
    assert model.policy.actor.optimizer.defaults["betas"] == (0.9, 0.999)
    saved = yaml.load((run.run_folder / ENV_ID / "config.yml").read_text(), Loader=_ZooConfigLoader)
    assert saved["policy"] == HEAD_VARIANTS[variant]
    assert (saved["noise_type"], saved["noise_std"]) == ("normal", 0.25)


@pytest.mark.parametrize(("algo", "variant"), RUNS)
def test_train_writes_paramact_tags(zoo_runs: dict[tuple[str, str], ZooRun], algo: str, variant: str) -> None:
    run = zoo_runs[algo, variant]
    assert run.result.returncode == 0, _explain(run.result)
    [log_dir] = (run.tensorboard / ENV_ID).glob(f"{algo.upper()}_*")
    accumulator = EventAccumulator(str(log_dir), size_guidance={"scalars": 0, "histograms": 0, "images": 0})
    accumulator.Reload()
    scalars = set(accumulator.Tags()["scalars"])
    assert "paramact/smoothness/caps_sm" in scalars
    [first_actuator] = load_hyperparams(algo, ENV_ID)["callback"][0][CALLBACK]["actuator_names"]
    k_tags = {tag for tag in scalars if tag.startswith("paramact/k_mean/")}
    if variant == "param":
        assert k_tags == {f"paramact/k_mean/{first_actuator}"}
        # log_freq=100 over 300 steps: one record at 100, 200 and 300
        assert [event.step for event in accumulator.Scalars(f"paramact/k_mean/{first_actuator}")] == [100, 200, 300]
    else:
        assert k_tags == set()


@pytest.mark.parametrize(("algo", "variant"), list(STOCHASTIC_RUNS))
def test_train_sac_and_tqc(zoo_runs: dict[tuple[str, str], ZooRun], algo: str, variant: str) -> None:
    run = zoo_runs[algo, variant]
    assert run.result.returncode == 0, _explain(run.result)
    algo_class, policy_class = STOCHASTIC_RUNS[algo, variant]
    model = algo_class.load(run.run_folder / f"{ENV_ID}.zip", device="cpu")
    assert type(model.policy) is policy_class
    assert (model.num_timesteps, model.learning_starts, model.batch_size) == (300, 50, 64)
    assert model.lr_schedule(1.0) == 1e-3 and model.ent_coef == "auto"  # rl-zoo3's Pendulum entry, SAC's default
    [log_dir] = (run.tensorboard / ENV_ID).glob(f"{algo_class.__name__}_*")  # SB3's tb_log_name: the class's
    accumulator = EventAccumulator(str(log_dir), size_guidance={"scalars": 0})
    accumulator.Reload()
    scalars = set(accumulator.Tags()["scalars"])
    assert "paramact/smoothness/caps_sm" in scalars
    assert ("paramact/k_mean/torque" in scalars) == (variant == "param")


def test_enjoy_runs_the_saved_param_model(zoo_runs: dict[tuple[str, str], ZooRun], tmp_path: Path) -> None:
    run = zoo_runs["ddpg", "param"]
    assert run.result.returncode == 0, _explain(run.result)
    # python -m rl_zoo3.enjoy --algo ddpg --env Pendulum-v1 -f <log folder> --no-render
    args = [sys.executable, "-m", "rl_zoo3.enjoy", "--algo", "ddpg", "--env", ENV_ID, "-f", str(run.log_folder)]
    result = _run([*args, "--no-render", "-n", "210"], tmp_path)
    assert result.returncode == 0, _explain(result)
    assert f"Loading {run.run_folder / ENV_ID}.zip" in result.stdout
    assert "Episode Reward:" in result.stdout  # one full 200-step episode was played


def _rliable_import_is_broken() -> bool:
    try:
        import rliable.library  # noqa: F401
    except ImportError:
        return False  # rl-zoo3 handles a missing rliable itself
    except TypeError as error:
        assert "deprecate_kwarg" in str(error)
        return True
    return False


def _plot_command(module: str) -> list[str]:
    """``python -m <module>``; if rl-zoo3's optional rliable import crashes, the same run without rliable.

    ``rl_zoo3.plots`` imports rliable when it is installed and handles only its ImportError; arch < 8 (which
    rliable imports) raises a TypeError with pandas >= 3. Blocking rliable gives rl-zoo3's own
    no-rliable path, which is what the ``zoo`` extra installs.
    """
    if not _rliable_import_is_broken():
        return [sys.executable, "-m", module]
    shim = f"import runpy, sys; sys.modules['rliable'] = None; runpy.run_module({module!r}, run_name='__main__')"
    return [sys.executable, "-c", shim]


def test_plots_work_on_the_logs(zoo_runs: dict[tuple[str, str], ZooRun], tmp_path: Path) -> None:
    assert all(run.result.returncode == 0 for run in zoo_runs.values())
    param, classic = zoo_runs["ddpg", "param"].log_folder, zoo_runs["ddpg", "classic"].log_folder
    # python -m rl_zoo3.plots.plot_train -a ddpg -e Pendulum-v1 -f <log folder>
    args = ["-a", "ddpg", "-e", ENV_ID, "-f", str(param), "-w", "1"]
    result = _run([*_plot_command("rl_zoo3.plots.plot_train"), *args], tmp_path)
    assert result.returncode == 0, _explain(result)
    assert "No data available" not in result.stdout
    # python -m rl_zoo3.plots.all_plots -a ddpg td3 -e Pendulum-v1 -f logs_param logs_classic -l param classic
    args = ["-a", "ddpg", "td3", "-e", ENV_ID, "-f", str(param), str(classic), "-l", "param", "classic"]
    result = _run([*_plot_command("rl_zoo3.plots.all_plots"), *args, "--no-display", "-o", "results"], tmp_path)
    assert result.returncode == 0, _explain(result)
    with (tmp_path / "results.pkl").open("rb") as file:
        results = pickle.load(file)[ENV_ID]
    assert {"DDPG-param", "DDPG-classic", "TD3-param", "TD3-classic"} <= set(results)
    assert list(results["DDPG-param"]["timesteps"]) == [150, 300]


def test_hyperparams_command(capsys: pytest.CaptureFixture[str]) -> None:
    assert hyperparams_main([]) == 0
    assert capsys.readouterr().out == f"{hyperparams_dir()}\n"
    assert hyperparams_main(["ddpg", "td3"]) == 0
    assert capsys.readouterr().out.split() == [str(hyperparams_file("ddpg")), str(hyperparams_file("td3"))]
    assert hyperparams_main(["--list", "td3"]) == 0
    assert capsys.readouterr().out == "td3: Pendulum-v1 LunarLanderContinuous-v3 BipedalWalker-v3\n"
    assert hyperparams_main(["td3", "--env", "BipedalWalker-v3", "--variant", "classic"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed == {"BipedalWalker-v3": load_hyperparams("td3", "BipedalWalker-v3", "classic")}
    for argv, message in [
        (["ppo"], "unknown ALGO ['ppo']; choose from ['ddpg', 'td3', 'sac', 'tqc', 'crossq', 'caps_ddpg', 'caps_td3']"),
        (["ddpg", "td3", "--env", ENV_ID], "--env needs exactly one ALGO"),
        (["--variant", "classic"], "--variant only applies with --env"),
        (["ddpg", "--env", "Pendulum-v0"], "env_id must be one of ['Pendulum-v1'"),
    ]:
        with pytest.raises(SystemExit) as exit_info:
            hyperparams_main(argv)
        assert exit_info.value.code == 2
        assert message in capsys.readouterr().err


@pytest.mark.xdist_group("wheel-build")  # pip builds in the checkout's build/: one at a time
def test_wheel_ships_the_registry(tmp_path: Path) -> None:
    """``pip install .`` (not editable) puts the YAML files inside the package, where the command finds them."""
    wheels, site = tmp_path / "wheels", tmp_path / "site"
    build = [sys.executable, "-m", "pip", "wheel", str(REPO), "--no-deps", "-q", "-w", str(wheels)]
    if importlib.util.find_spec("setuptools") is not None:
        build.append("--no-build-isolation")  # offline and faster; otherwise pip fetches setuptools
    result = _run(build, tmp_path)
    assert result.returncode == 0, _explain(result)
    [wheel] = wheels.glob("sb3_paramact-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        for algo in KNOWN_ALGOS:
            assert archive.read(f"sb3_paramact/hyperparams/{algo}.yml") == hyperparams_file(algo).read_bytes()
        assert not [name for name in archive.namelist() if name.startswith("hyperparams/")]
    install = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q", "--target", str(site)]
    result = _run([*install, str(wheel)], tmp_path)
    assert result.returncode == 0, _explain(result)
    show = (
        "import sb3_paramact, sb3_paramact.zoo.hyperparams_command as z; print(sb3_paramact.__file__); z.main(['ddpg'])"
    )
    result = subprocess.run(
        [sys.executable, "-c", show],
        cwd=tmp_path,
        env={**ENV, "PYTHONPATH": str(site)},
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        check=False,
    )
    assert result.returncode == 0, _explain(result)
    package_file, conf_file = result.stdout.split()
    assert Path(package_file).parent == site / "sb3_paramact"  # the installed copy, not the checkout
    assert Path(conf_file) == site / "sb3_paramact" / "hyperparams" / "ddpg.yml"
