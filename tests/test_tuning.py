"""rl-zoo3's ``--optimize`` with the head's search space (:mod:`sb3_paramact.zoo.tuning`) and ``sb3-paramact tuned``.

In-process tests draw trials from seeded Optuna studies and build (not train) the models; the end-to-end tests run
tiny studies (a few trials of 300 steps) through ``python -m rl_zoo3.train --optimize`` as a user types it.
"""

from __future__ import annotations

import copy
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
import pytest
import rl_zoo3.hyperparams_opt as zoo_opt
import yaml
from sb3_contrib import CrossQ
from stable_baselines3 import TD3

from sb3_paramact import ClassicTanhPolicy, ParamTanhPolicy
from sb3_paramact.algorithms import ALGORITHMS
from sb3_paramact.experiments.common.options import parse_setting
from sb3_paramact.experiments.compare.command import build_parser, grid_from_args
from sb3_paramact.experiments.compare.command import main as compare_main
from sb3_paramact.zoo import tuning
from sb3_paramact.zoo.tuned_command import main as tuned_main
from tests.blocking import run_command_without

ENV_ID = "Pendulum-v1"
ENV = {**os.environ, "MPLBACKEND": "Agg", "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore"}
TIMEOUT = 120
#: The algorithms with head policies; rl-zoo3 has a sampler of its own for the first four (CrossQ's is this package's).
HEAD_ALGOS = ("ddpg", "td3", "sac", "tqc", "crossq")
ZOO_SAMPLED = HEAD_ALGOS[:4]
#: rl-zoo3's own samplers, as ``rl_zoo3.hyperparams_opt`` defines them (the tables may hold ours by now).
ORIGINAL = {algo: getattr(zoo_opt, f"sample_{'td3' if algo == 'ddpg' else algo}_params") for algo in ZOO_SAMPLED}
OWN_KWARGS = {"net_arch": [8], "k_range": [0.05, 25.0], "weight_norm": True}
"""The run's own policy_kwargs (the classic head's: without k_range, which it does not take)."""


def _own_kwargs(policy: str) -> dict[str, Any]:
    return {k: copy.deepcopy(v) for k, v in OWN_KWARGS.items() if "Classic" not in policy or k != "k_range"}


def _entry(policy: str) -> dict[str, Any]:
    return {
        "n_timesteps": 300,
        "policy": policy,
        "learning_starts": 250,
        "noise_type": "normal",
        "noise_std": 0.25,
        "policy_kwargs": _own_kwargs(policy),
    }


def _args() -> dict[str, Any]:
    return {"using_her_replay_buffer": False, "her_kwargs": {}}


def _trials(algo: str, policy: str, n: int = 3, seed: int = 0) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """``n`` trials of a seeded random study: (trial.params, what the sampler returned) each."""
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=seed), direction="maximize")
    drawn = []
    for _ in range(n):
        trial = study.ask()
        settings = {"policy": policy, "policy_kwargs": _own_kwargs(policy)}
        sampled = tuning.sample_params(algo, tuning.base_sampler(algo), trial, 1, 1, _args(), settings)
        drawn.append((trial.params, sampled))
    return drawn


def _comparable(sampled: dict[str, Any]) -> dict[str, Any]:
    """``sampled`` with its action noise as text (noise objects compare by identity)."""
    return {key: repr(value) if key == "action_noise" else value for key, value in sampled.items()}


@pytest.mark.parametrize("algo", ZOO_SAMPLED)
def test_a_policy_without_head_gets_rl_zoo3s_sampler_exactly(algo: str) -> None:
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0), direction="maximize")
    expected = []
    for _ in range(3):
        trial = study.ask()
        sampled = _comparable(ORIGINAL[algo](trial, 1, 1, _args()))
        expected.append((trial.params, sampled))
    drawn = [(params, _comparable(sampled)) for params, sampled in _trials(algo, "MlpPolicy")]
    assert drawn == expected


@pytest.mark.parametrize("algo", HEAD_ALGOS)
def test_both_heads_get_the_same_trials(algo: str) -> None:
    param, classic = _trials(algo, "ParamTanhPolicy"), _trials(algo, "ClassicTanhPolicy")
    for (p_params, p_sampled), (c_params, c_sampled) in zip(param, classic):
        head = {name: p_params.pop(name) for name in tuning.HEAD_SPACE}
        unused = {name[len(tuning.UNUSED_PREFIX) :]: value for name, value in c_params.items() if name not in p_params}
        assert unused == head  # drawn, under their unused_ names
        assert {k: v for k, v in c_params.items() if k in p_params} == p_params
        # The classic head's policy_kwargs: the run's own with rl-zoo3's net_arch, no head option.
        drawn_kwargs = tuning.base_converter(algo)(p_params)["policy_kwargs"]  # net_arch; TQC: n_quantiles too
        assert c_sampled["policy_kwargs"] == {**_own_kwargs("ClassicTanhPolicy"), **drawn_kwargs}
        assert p_sampled["policy_kwargs"] == {
            **c_sampled["policy_kwargs"],
            "k_range": (OWN_KWARGS["k_range"][0], head["k_max"]),
            "k_init": head["k_init"],
            "branch_from": head["branch_from"],
        }
        p_rest, c_rest = (
            {k: v for k, v in _comparable(s).items() if k != "policy_kwargs"} for s in (p_sampled, c_sampled)
        )
        assert p_rest == c_rest


@pytest.mark.parametrize("algo", HEAD_ALGOS)
@pytest.mark.parametrize("variant", ["param", "classic"])
def test_the_sampled_head_settings_build_the_model(algo: str, variant: str) -> None:
    policy = {"param": "ParamTanhPolicy", "classic": "ClassicTanhPolicy"}[variant]
    for params, sampled in _trials(algo, policy, n=2):
        sampled["policy_kwargs"]["net_arch"] = [8]  # rl-zoo3's nets are large for a test; the rest as drawn
        model = ALGORITHMS[algo].load()(policy, ENV_ID, device="cpu", **sampled)
        options = model.policy.head_options
        assert options.variant == variant and options.weight_norm is True  # the run's own option kept
        if variant == "param":
            assert options.k_range == (OWN_KWARGS["k_range"][0], params["k_max"])
            assert (options.k_init, options.branch_from) == (params["k_init"], params["branch_from"])


@pytest.mark.parametrize("algo", HEAD_ALGOS)
@pytest.mark.parametrize("policy", ["ParamTanhPolicy", "ClassicTanhPolicy", "MlpPolicy"])
def test_the_converter_gives_what_the_trial_trained_with(algo: str, policy: str) -> None:
    merge = policy != "MlpPolicy"
    for params, sampled in _trials(algo, policy):
        converted = tuning.convert_params(algo, params, _own_kwargs(policy) if merge else None)
        noise = (converted.pop("noise_type", None), converted.pop("noise_std", None))
        assert (noise[0] is not None) == ("action_noise" in sampled)  # rl-zoo3's YAML keys for the noise object
        sampled.pop("action_noise", None)
        assert converted == sampled


def test_the_head_space_refuses_a_k_range_it_cannot_fit() -> None:
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    settings = {"policy": "ParamTanhPolicy", "policy_kwargs": {"k_range": [0.5, 25.0]}}  # k_init may be 0.25
    with pytest.raises(ValueError, match=r"k_range \[0.5, 25.0\].*k_init searched \(0.25\)"):
        for _ in range(20):
            tuning.sample_params("td3", tuning.base_sampler("td3"), study.ask(), 1, 1, _args(), settings)


def test_install_puts_a_sampler_for_every_algorithm_once() -> None:
    installed = tuning.install_samplers()  # also done by import sb3_paramact here, as rl_zoo3 came first
    assert set(installed) == {*ALGORITHMS, "crossq"}
    tables = (dict(zoo_opt.HYPERPARAMS_SAMPLER), dict(zoo_opt.HYPERPARAMS_CONVERTER))
    assert tuning.install_samplers() == installed
    assert tables == (zoo_opt.HYPERPARAMS_SAMPLER, zoo_opt.HYPERPARAMS_CONVERTER)  # the same functions again
    assert zoo_opt.HYPERPARAMS_SAMPLER["caps_td3"].__wrapped__ is zoo_opt.sample_td3_params
    assert zoo_opt.HYPERPARAMS_SAMPLER["ppo"] is zoo_opt.sample_ppo_params  # rl-zoo3's other algorithms untouched


def test_the_sampler_outside_rl_zoo3s_objective_says_what_to_call() -> None:
    tuning.install_samplers()
    trial = optuna.create_study().ask()
    with pytest.raises(RuntimeError, match="sample_params"):
        zoo_opt.HYPERPARAMS_SAMPLER["td3"](trial, 1, 1, _args())


def test_crossq_has_a_search_space_that_crossq_takes() -> None:
    trial = optuna.trial.FixedTrial(
        {"one_minus_gamma": 0.01, "batch_size_pow": 6, "learning_rate": 1e-3, "train_freq": 2, "policy_delay": 2}
        | {"net_arch": "small"}
    )
    sampled = tuning.sample_crossq_params(trial, 1, 1, _args())
    assert sampled == tuning.convert_crossq_params(trial.params)
    assert sampled["policy_kwargs"] == {"net_arch": tuning.CROSSQ_NET_ARCH["small"]} and "tau" not in sampled
    model = CrossQ("MlpPolicy", ENV_ID, learning_starts=50, device="cpu", seed=0, **sampled)
    model.learn(100)
    assert (model.gamma, model.batch_size, model.policy_delay) == (0.99, 64, 2)


# End to end: rl-zoo3's command line.


def _run(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=TIMEOUT, check=False)


def _explain(result: subprocess.CompletedProcess[str]) -> str:
    return f"exit {result.returncode}\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"


def _storage(path: Path) -> optuna.storages.JournalStorage:
    return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(path)))


def _write_conf(path: Path, policy: str, algo: str = "td3") -> Path:
    entry = _entry(policy)
    if algo == "crossq":
        entry = {key: entry[key] for key in ("n_timesteps", "policy", "learning_starts")}
    path.write_text(yaml.safe_dump({ENV_ID: entry}), encoding="utf-8")
    return path


def _optimize(
    folder: Path, conf: Path, study: str, *extra: str, algo: str = "td3", trials: int = 3, packages: bool = True
) -> subprocess.CompletedProcess[str]:
    args = [sys.executable, "-m", "rl_zoo3.train", "--algo", algo, "--env", ENV_ID, "--conf-file", str(conf)]
    args += ["--gym-packages", "sb3_paramact"] if packages else []
    args += ["--optimize", "--n-trials", str(trials), "--n-timesteps", "300", "--sampler", "random", "--seed", "3"]
    args += ["--n-evaluations", "2", "--eval-episodes", "1", "--num-threads", "1", "--no-optim-plots"]
    args += ["--storage", str(folder / f"{study}.log"), "--study-name", study, "-f", str(folder / "logs"), *extra]
    return _run(args, folder)


@dataclass
class Study:
    """A finished tiny study: its storage, name, conf file and rl-zoo3's optimization log folder."""

    storage: Path
    name: str
    conf: Path
    trials_folder: Path

    def load(self) -> optuna.Study:
        return optuna.load_study(study_name=self.name, storage=_storage(self.storage))


@pytest.fixture(scope="module")
def studies(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Study]]:
    """One TD3 study per head, same seed: 2 trials of 300 steps each, models kept in the optimization log."""
    found = {}
    for variant, policy in (("param", "ParamTanhPolicy"), ("classic", "ClassicTanhPolicy")):
        folder = tmp_path_factory.mktemp(variant)  # a log folder each: rl-zoo3's report names the study by its options
        conf = _write_conf(folder / f"{variant}.yml", policy)
        logs = ("--optimization-log-path", str(folder / "trials"))
        result = _optimize(folder, conf, variant, "--pruner", "none", *logs, trials=2)
        assert result.returncode == 0, _explain(result)
        found[variant] = Study(folder / f"{variant}.log", variant, conf, folder / "trials")
    yield found


@pytest.mark.slow
def test_optimize_trains_the_sampled_head(studies: dict[str, Study]) -> None:
    study = studies["param"].load()
    assert [trial.state.name for trial in study.trials] == ["COMPLETE"] * 2
    for trial in study.trials:
        model = TD3.load(studies["param"].trials_folder / f"trial_{trial.number}" / "best_model.zip", device="cpu")
        assert type(model.policy) is ParamTanhPolicy
        options, params = model.policy.head_options, trial.params
        assert options.k_range == (OWN_KWARGS["k_range"][0], params["k_max"])  # the run's k_min, the drawn k_max
        assert (options.k_init, options.branch_from, options.weight_norm) == (
            params["k_init"],
            params["branch_from"],
            True,
        )
        assert model.learning_rate == params["learning_rate"] and trial.user_attrs["head"] == "param"


@pytest.mark.slow
def test_optimize_gives_the_classic_head_the_same_trials(studies: dict[str, Study]) -> None:
    param, classic = studies["param"].load(), studies["classic"].load()
    for p_trial, c_trial in zip(param.trials, classic.trials, strict=True):
        shared = {name: value for name, value in p_trial.params.items() if name not in tuning.HEAD_SPACE}
        assert {name: c_trial.params[name] for name in shared} == shared
        assert {name: c_trial.params[tuning.UNUSED_PREFIX + name] for name in tuning.HEAD_SPACE} == {
            name: p_trial.params[name] for name in tuning.HEAD_SPACE
        }
        model = TD3.load(studies["classic"].trials_folder / f"trial_{c_trial.number}" / "best_model.zip", device="cpu")
        assert type(model.policy) is ClassicTanhPolicy and model.policy.head_options.weight_norm is True


@pytest.mark.slow
def test_a_study_resumes_with_its_head_and_refuses_the_other(studies: dict[str, Study], tmp_path: Path) -> None:
    folder = tmp_path
    shutil.copy(studies["param"].storage, folder / "param.log")  # a copy: the other tests read its 2 trials
    param = Study(folder / "param.log", "param", studies["param"].conf, folder)
    refused = _optimize(folder, studies["classic"].conf, param.name, "--pruner", "none", trials=1)
    assert refused.returncode != 0
    assert "was made with policy ParamTanhPolicy" in refused.stderr and "its own --study-name" in refused.stderr
    resumed = _optimize(folder, param.conf, param.name, "--pruner", "none", trials=1)
    assert resumed.returncode == 0, _explain(resumed)
    states = [trial.state.name for trial in param.load().trials]
    assert states == ["COMPLETE"] * 2 + ["FAIL", "COMPLETE"]  # the refused trial fails, the resumed one runs
    assert param.load().trials[-1].params.keys() == param.load().trials[0].params.keys()


@pytest.mark.slow
def test_the_median_pruner_prunes_head_trials(tmp_path: Path) -> None:
    """A first trial with the best return Pendulum allows (0) at every evaluation: every later trial is pruned."""
    conf = _write_conf(tmp_path / "param.yml", "ParamTanhPolicy")
    study = optuna.create_study(study_name="pruned", storage=_storage(tmp_path / "pruned.log"), direction="maximize")
    study.add_trial(optuna.trial.create_trial(value=0.0, intermediate_values={1: 0.0, 2: 0.0}))
    result = _optimize(tmp_path, conf, "pruned", "--pruner", "median", "--n-startup-trials", "1", trials=2)
    assert result.returncode == 0, _explain(result)
    trials = optuna.load_study(study_name="pruned", storage=_storage(tmp_path / "pruned.log")).trials[1:]
    assert [(trial.state.name, trial.last_step) for trial in trials] == [("PRUNED", 1)] * 2
    assert all(set(tuning.HEAD_SPACE) <= set(trial.params) for trial in trials)


@pytest.mark.slow
def test_a_policy_without_head_tunes_as_without_the_package(tmp_path: Path) -> None:
    conf = _write_conf(tmp_path / "mlp.yml", "MlpPolicy")
    params = []
    for packages in (True, False):
        result = _optimize(tmp_path, conf, f"mlp-{packages}", "--pruner", "none", trials=1, packages=packages)
        assert result.returncode == 0, _explain(result)
        study = optuna.load_study(study_name=f"mlp-{packages}", storage=_storage(tmp_path / f"mlp-{packages}.log"))
        params.append([(trial.params, trial.value) for trial in study.trials])
    assert params[0] == params[1]


@pytest.mark.slow
def test_optimize_crossq(tmp_path: Path) -> None:
    conf = _write_conf(tmp_path / "crossq.yml", "MlpPolicy", algo="crossq")
    result = _optimize(tmp_path, conf, "crossq", "--pruner", "none", algo="crossq", trials=1)
    assert result.returncode == 0, _explain(result)
    [trial] = optuna.load_study(study_name="crossq", storage=_storage(tmp_path / "crossq.log")).trials
    assert trial.state.name == "COMPLETE" and "policy_delay" in trial.params and "tau" not in trial.params


def _tuned(study: Study, out: Path, *extra: str) -> dict[str, Any]:
    argv = [str(study.storage), "--study-name", study.name, "--algo", "td3", "--env", ENV_ID]
    assert tuned_main([*argv, "--conf-file", str(study.conf), "--out", str(out), *extra]) == 0
    return yaml.safe_load(out.read_text(encoding="utf-8"))[ENV_ID]  # type: ignore[no-any-return]


@pytest.mark.slow
def test_tuned_writes_the_best_trial_and_compare_reads_it(studies: dict[str, Study], tmp_path: Path) -> None:
    files, best = {}, {}
    for variant, study in studies.items():
        files[variant] = tmp_path / f"best-{variant}.yml"
        entry = _tuned(study, files[variant])
        best[variant] = study.load().best_trial
        expected = tuning.convert_params("td3", best[variant].params, _own_kwargs(study.load().user_attrs["policy"]))
        if expected["noise_type"] is None:  # the trial drew no noise: rl-zoo3 kept the run's own
            del expected["noise_type"], expected["noise_std"]
        policy_kwargs = {
            key: list(v) if isinstance(v, tuple) else v for key, v in expected.pop("policy_kwargs").items()
        }
        assert entry == {**_entry(entry["policy"]), **expected, "policy_kwargs": policy_kwargs}
    grid = ["--preset", "quick", "--algo", "td3", "--envs", ENV_ID, "--seeds", "1", "--n-timesteps", "300"]
    conf_files = ["--conf-file", str(files["param"]), "--conf-file", str(files["classic"])]
    _, specs = grid_from_args(build_parser().parse_args([*grid, *conf_files]))
    assert sorted(spec.variant for spec in specs) == ["classic", "param"]
    for spec in specs:  # the quick preset's own net_arch and learning_starts stay off the tuned entries
        entry = yaml.safe_load(files[spec.variant].read_text(encoding="utf-8"))[ENV_ID]
        assert {key: spec.settings[key] for key in entry} == entry
    # The same settings through --set (one variant: --set applies to every variant), over the registry's entry.
    entry = yaml.safe_load(files["param"].read_text(encoding="utf-8"))[ENV_ID]
    sets = [
        arg for key, value in entry.items() if key != "policy" for arg in ("--set", f"{key}={yaml.safe_dump(value)}")
    ]
    _, [spec] = grid_from_args(build_parser().parse_args([*grid, "--variants", "param", *sets]))
    assert {key: spec.settings[key] for key in entry} == entry
    assert parse_setting(f"policy_kwargs={yaml.safe_dump(entry['policy_kwargs'])}")[1] == entry["policy_kwargs"]


@pytest.mark.slow
def test_tuned_refuses_a_conf_file_the_study_did_not_run(
    studies: dict[str, Study], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = tmp_path / "other.yml"
    entry = _entry("ParamTanhPolicy")
    entry["learning_starts"] = 100
    other.write_text(yaml.safe_dump({ENV_ID: entry}), encoding="utf-8")
    argv = [str(studies["param"].storage), "--algo", "td3", "--env", ENV_ID, "--conf-file", str(other)]
    with pytest.raises(SystemExit) as exit_info:
        tuned_main(argv)
    assert exit_info.value.code == 2
    assert (
        "the study ran with learning_starts=250, and the --conf-file entry has learning_starts=100"
        in capsys.readouterr().err
    )


@pytest.mark.slow
def test_rl_zoo3_trains_the_tuned_entry(studies: dict[str, Study], tmp_path: Path) -> None:
    best = tmp_path / "best.yml"
    entry = _tuned(studies["param"], best)
    args = [sys.executable, "-m", "rl_zoo3.train", "--algo", "td3", "--env", ENV_ID, "--conf-file", str(best)]
    args += ["--gym-packages", "sb3_paramact", "-n", "300", "--seed", "0", "-f", str(tmp_path / "logs")]
    result = _run([*args, "--num-threads", "1", "--eval-freq", "-1"], tmp_path)
    assert result.returncode == 0, _explain(result)
    model = TD3.load(tmp_path / "logs" / "td3" / f"{ENV_ID}_1" / f"{ENV_ID}.zip", device="cpu")
    assert model.policy.head_options.k_range == tuple(entry["policy_kwargs"]["k_range"])
    assert model.lr_schedule(1.0) == pytest.approx(entry["learning_rate"])


@pytest.mark.xdist_group("wheel-build")  # pip builds in the checkout's build/: one at a time
@pytest.mark.slow
def test_optimize_runs_from_the_installed_wheel(tmp_path: Path) -> None:
    """From the installed wheel (not the checkout): the search draws the head's values, ``tuned`` reads them."""
    repo, wheels, site = Path(__file__).resolve().parents[1], tmp_path / "wheels", tmp_path / "site"
    build = [sys.executable, "-m", "pip", "wheel", str(repo), "--no-deps", "-q", "-w", str(wheels)]
    result = _run([*build, "--no-build-isolation"], tmp_path)  # offline: the venv's setuptools
    assert result.returncode == 0, _explain(result)
    [wheel] = wheels.glob("sb3_paramact-*.whl")
    install = [sys.executable, "-m", "pip", "install", "--no-deps", "--no-index", "-q", "--target", str(site)]
    result = _run([*install, str(wheel)], tmp_path)
    assert result.returncode == 0, _explain(result)
    conf = site / "sb3_paramact" / "hyperparams" / "td3.yml"
    env = {**ENV, "PYTHONPATH": str(site)}
    args = [sys.executable, "-m", "rl_zoo3.train", "--algo", "td3", "--env", ENV_ID, "--conf-file", str(conf)]
    args += ["--gym-packages", "sb3_paramact", "--optimize", "--n-trials", "1", "--n-timesteps", "300", "--seed", "0"]
    args += ["--sampler", "random", "--pruner", "none", "--n-evaluations", "2", "--eval-episodes", "1"]
    args += ["--num-threads", "1", "--no-optim-plots", "--storage", str(tmp_path / "w.log"), "--study-name", "w"]
    options: dict[str, Any] = {"cwd": tmp_path, "env": env, "capture_output": True, "text": True, "timeout": TIMEOUT}
    run = subprocess.run([*args, "-f", str(tmp_path / "logs")], **options)
    assert run.returncode == 0, _explain(run)
    [trial] = optuna.load_study(study_name="w", storage=_storage(tmp_path / "w.log")).trials
    assert set(tuning.HEAD_SPACE) <= set(trial.params)
    tuned = [sys.executable, "-m", "sb3_paramact.cli", "tuned", str(tmp_path / "w.log"), "--algo", "td3"]
    run = subprocess.run(
        [*tuned, "--env", ENV_ID], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=TIMEOUT
    )
    assert run.returncode == 0, _explain(run)
    assert f"over the {ENV_ID} entry of {conf}" in run.stdout  # the installed copy's file, not the checkout's
    entry = yaml.safe_load(run.stdout)[ENV_ID]
    assert entry["policy_kwargs"]["k_range"][1] == trial.params["k_max"]


@pytest.mark.parametrize(
    ("files", "message"),
    [
        ({"mlp.yml": "MlpPolicy"}, "has no entry for ['Pendulum-v1'] whose policy is that of a variant that runs"),
        (
            {"a.yml": "ParamTanhPolicy", "b.yml": "ParamTanhPolicy"},
            "both give the ParamTanhPolicy entry of Pendulum-v1",
        ),
        ({"missing.yml": None}, "cannot be read: No such file or directory"),
    ],
)
def test_compare_refuses_a_conf_file_it_cannot_use(
    files: dict[str, str | None], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["--preset", "quick", "--algo", "td3", "--out", str(tmp_path / "out")]
    for name, policy in files.items():
        if policy is not None:
            _write_conf(tmp_path / name, policy)
        argv += ["--conf-file", str(tmp_path / name)]
    with pytest.raises(SystemExit) as exit_info:
        compare_main(argv)
    assert exit_info.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("sb3-paramact compare: error: --conf-file") and message in last


@pytest.mark.slow
def test_tuned_reads_rl_zoo3s_report_as_its_storage(studies: dict[str, Study], tmp_path: Path) -> None:
    study = studies["param"]
    [report] = (study.storage.parent / "logs" / "td3").glob("report_*.pkl")
    argv = ["--algo", "td3", "--env", ENV_ID, "--conf-file", str(study.conf)]
    assert tuned_main([str(report), *argv, "--trust-pickle", "--out", str(tmp_path / "from-report.yml")]) == 0
    from_report = yaml.safe_load((tmp_path / "from-report.yml").read_text(encoding="utf-8"))
    assert from_report == {ENV_ID: _tuned(study, tmp_path / "from-storage.yml")}


def test_a_plain_import_loads_neither_rl_zoo3_nor_the_samplers() -> None:
    code = "import sb3_paramact\nprint(sorted(m for m in sys.modules if m.split('.')[0] in ('rl_zoo3', 'optuna')))\n"
    code += "print('sb3_paramact.zoo.tuning' in sys.modules)\n"
    result = subprocess.run([sys.executable, "-c", "import sys\n" + code], env=ENV, capture_output=True, text=True)
    assert result.returncode == 0, _explain(result)
    assert result.stdout.split("\n")[:2] == ["[]", "False"]


def test_tuned_without_the_zoo_extra_is_one_line_with_the_pip_command(tmp_path: Path) -> None:
    result = run_command_without(["rl_zoo3"], ["tuned", "s.log", "--algo", "td3", "--env", ENV_ID], cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().splitlines() == [
        "sb3-paramact tuned: error: this command needs rl_zoo3: pip install 'sb3-paramact[zoo]' "
        "(from a clone: pip install -e '.[zoo]')"
    ]
