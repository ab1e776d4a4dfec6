"""``sb3-paramact tuned`` and rl-zoo3's ``--optimize`` with files and settings they must not trust (issue #48).

Studies are made here as rl-zoo3 makes them (a journal file, its recorded command and policy, trials drawn by the
package's sampler), so that ``tuned`` runs in a subprocess as a user types it; the ``--optimize`` tests run
``python -m rl_zoo3.train`` and stop at the first trial, before any training.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import resource
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path
from typing import Any

import optuna
import pytest
import yaml

from sb3_paramact.zoo import tuning
from sb3_paramact.zoo.tuned_command import main as tuned_main
from sb3_paramact.zoo.tuned_command import recorded_option

ENV_ID = "Pendulum-v1"
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore", "PYTHONDONTWRITEBYTECODE": "1"}
TIMEOUT = 120
POLICY_KWARGS = {"net_arch": [8], "k_range": [0.05, 25.0]}
ENTRY = {"n_timesteps": 300, "policy": "ParamTanhPolicy", "learning_starts": 250, "policy_kwargs": POLICY_KWARGS}
COMMAND = f"python -m rl_zoo3.train --algo td3 --env {ENV_ID} --conf-file conf.yml --optimize --storage s.log"


def _journal(path: Path) -> optuna.storages.JournalStorage:
    return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(path)))


def _args() -> dict[str, Any]:
    return {"using_her_replay_buffer": False, "her_kwargs": {}}


def _fill(study: optuna.Study, command: str = COMMAND) -> optuna.Study:
    """Record what rl-zoo3 records, and two trials drawn by the package's TD3 sampler, in ``study``."""
    study.set_user_attr("command", command)
    study.set_user_attr("policy", ENTRY["policy"])
    for value in (-300.0, -200.0):
        trial = study.ask()
        tuning.sample_params("td3", tuning.base_sampler("td3"), trial, 1, 1, _args(), ENTRY)
        study.tell(trial, value)
    return study


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with rl-zoo3's study ``s`` of TD3 on Pendulum (``s.log``) and the file it ran with (``conf.yml``)."""
    folder = tmp_path_factory.mktemp("made")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    _fill(optuna.create_study(study_name="s", storage=_journal(folder / "s.log"), direction="maximize"))
    (folder / "conf.yml").write_text(yaml.safe_dump({ENV_ID: ENTRY}), encoding="utf-8")
    return folder


def _tuned(args: list[str], cwd: Path, **options: Any) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "sb3_paramact.cli", "tuned", *args]
    return subprocess.run(command, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=TIMEOUT, **options)


def _refused(result: subprocess.CompletedProcess[str]) -> str:
    """The one error line of a refused command (argparse's usage lines before it)."""
    assert result.returncode == 2, result.stderr[-3000:]
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    return result.stderr.strip().splitlines()[-1]


def _study_args(study: str, *extra: str, conf: Path = Path("conf.yml")) -> list[str]:
    return [study, "--algo", "td3", "--env", ENV_ID, "--conf-file", str(conf), *extra]


# 1. rl-zoo3's report is a pickle: refused unless the user vouches for it.


class _Hostile:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.touch, (self.marker,))


def test_a_report_pickle_is_refused_and_runs_no_code(made: Path, tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    report = tmp_path / "report_Pendulum-v1_2-trials.pkl"
    report.write_bytes(pickle.dumps(_Hostile(marker)))
    line = _refused(_tuned(_study_args(str(report)), cwd=made))
    assert not marker.exists()
    assert line.startswith(f"sb3-paramact tuned: error: study {str(report)!r} is rl-zoo3's report, a pickle")
    assert "--storage" in line and "--trust-pickle" in line


def test_a_report_is_read_with_trust_pickle_as_its_storage(made: Path, tmp_path: Path) -> None:
    report = tmp_path / "report.pkl"
    report.write_bytes(pickle.dumps(optuna.load_study(study_name="s", storage=_journal(made / "s.log"))))
    outs = {}
    for name, study, extra in (("pkl", str(report), ["--trust-pickle"]), ("log", str(made / "s.log"), [])):
        argv = _study_args(study, *extra, conf=made / "conf.yml")
        assert tuned_main([*argv, "--out", str(tmp_path / f"{name}.yml")]) == 0
        outs[name] = yaml.safe_load((tmp_path / f"{name}.yml").read_text(encoding="utf-8"))
    assert outs["pkl"] == outs["log"]
    help_text = " ".join(_tuned(["--help"], cwd=made).stdout.split())
    assert "--trust-pickle" in help_text and "runs any code" in help_text


# 2. --out is replaced whole or kept.


def _file_size_limit(size: int) -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write then fails with EFBIG, as on a full disk
    resource.setrlimit(resource.RLIMIT_FSIZE, (size, size))


@pytest.mark.parametrize("existing", [True, False], ids=["replaced", "new"])
def test_a_failed_out_write_keeps_the_old_file_and_leaves_no_temporary_file(
    made: Path, tmp_path: Path, existing: bool
) -> None:
    out = tmp_path / "best.yml"
    old = "# my own entry\nPendulum-v1: {policy: ParamTanhPolicy}\n"
    if existing:
        out.write_text(old, encoding="utf-8")
    argv = _study_args(str(made / "s.log"), "--out", str(out))
    line = _refused(_tuned(argv, cwd=made, preexec_fn=lambda: _file_size_limit(16)))
    assert line.startswith(f"sb3-paramact tuned: error: --out {str(out)!r} cannot be written: File too large")
    assert sorted(p.name for p in tmp_path.iterdir()) == (["best.yml"] if existing else [])
    if existing:
        assert out.read_text(encoding="utf-8") == old and "; the existing file is kept" in line


def test_out_is_replaced_with_the_permissions_open_gives(made: Path, tmp_path: Path) -> None:
    out = tmp_path / "best.yml"
    out.write_text("old", encoding="utf-8")
    assert tuned_main(_study_args(str(made / "s.log"), "--out", str(out), conf=made / "conf.yml")) == 0
    assert ENV_ID in yaml.safe_load(out.read_text(encoding="utf-8"))
    mask = os.umask(0o022)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~mask and sorted(p.name for p in tmp_path.iterdir()) == ["best.yml"]


# 3. The study's recorded --algo and --env.


@pytest.mark.parametrize(
    ("option", "given", "conf"),
    [("--algo", "sac", None), ("--env", "MountainCarContinuous-v0", "conf.yml")],
)
def test_tuned_refuses_another_algo_or_env_than_the_study_ran(
    made: Path, option: str, given: str, conf: str | None, capsys: pytest.CaptureFixture[str]
) -> None:
    settings = {"--algo": "td3", "--env": ENV_ID, option: given}
    argv = [str(made / "s.log"), "--algo", settings["--algo"], "--env", settings["--env"]]
    argv += ["--conf-file", str(made / conf)] if conf else []
    with pytest.raises(SystemExit) as exit_info:
        tuned_main(argv)
    assert exit_info.value.code == 2
    recorded = {"--algo": "td3", "--env": ENV_ID}[option]
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"sb3-paramact tuned: error: the study 's' ran with {option} {recorded} (rl-zoo3 recorded its command), "
        f"and {option} {given} was given: give {option} {recorded}; see 'sb3-paramact tuned --help'"
    )


def test_the_recorded_option_is_read_as_argparse_reads_it() -> None:
    command = "python -m rl_zoo3.train --algo=ddpg --env Pendulum-v1 --env-kwargs g:9.81 --algo td3 -params x:1"
    assert (recorded_option(command, "--algo"), recorded_option(command, "--env")) == ("td3", ENV_ID)
    assert recorded_option("python -m rl_zoo3.train --optimize", "--algo") is None


# 4. and 5. Unreadable or missing studies: one line naming the file; nothing created, nothing blocks.


def _sqlite_without_optuna(path: Path) -> None:
    with sqlite3.connect(path) as connection:
        connection.execute("CREATE TABLE notes (text)")
    connection.close()


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("garbage.log", b"garbage\nmore garbage\n", "cannot be read as an Optuna storage: JSONDecodeError: Expecting"),
        ("other.log", b'{"a": 1}\n{"b": 2}\n', "cannot be read as an Optuna storage: KeyError"),
        ("empty.log", b"", "holds no Optuna study (an empty or unfinished storage)"),
        ("junk.db", b"junk" * 100, "'junk.db' is not an SQLite database (file is not a database)"),
        ("notes.db", None, "the SQLite file 'notes.db' holds no Optuna study"),
        ("s.json", b"{}", "is neither a journal .log file, a database URL (such as sqlite:///study.db) nor"),
    ],
)
def test_an_unreadable_study_is_one_line_naming_the_file(
    tmp_path: Path, name: str, content: bytes | None, message: str
) -> None:
    if content is None:
        _sqlite_without_optuna(tmp_path / name)
    else:
        (tmp_path / name).write_bytes(content)
    before = hashlib.sha256((tmp_path / name).read_bytes()).hexdigest()
    study = f"sqlite:///{name}" if name.endswith(".db") else name
    (tmp_path / "conf.yml").write_text(yaml.safe_dump({ENV_ID: ENTRY}), encoding="utf-8")
    line = _refused(_tuned(_study_args(study), cwd=tmp_path))
    assert line.startswith(f"sb3-paramact tuned: error: study {study!r}") and message in line
    assert hashlib.sha256((tmp_path / name).read_bytes()).hexdigest() == before  # no Optuna tables added


@pytest.mark.parametrize(
    ("study", "message"),
    [
        ("sqlite:///typo.db", "no such SQLite file 'typo.db'"),
        ("typo.log", "no such journal file 'typo.log'"),
        ("fifo.log", "'fifo.log' is a FIFO, not a regular file"),
        ("folder.log", "'folder.log' is a folder, not a regular file"),
        ("sqlite:///fifo.db", "'fifo.db' is a FIFO, not a regular file"),
    ],
)
def test_a_missing_or_special_study_file_is_refused_and_not_made(tmp_path: Path, study: str, message: str) -> None:
    os.mkfifo(tmp_path / "fifo.log")
    os.mkfifo(tmp_path / "fifo.db")
    (tmp_path / "folder.log").mkdir()
    (tmp_path / "conf.yml").write_text(yaml.safe_dump({ENV_ID: ENTRY}), encoding="utf-8")
    before = sorted(p.name for p in tmp_path.iterdir())
    line = _refused(_tuned(_study_args(study), cwd=tmp_path))  # a FIFO opened would block until the timeout
    assert line.startswith(f"sb3-paramact tuned: error: study {study!r}") and message in line
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_an_sqlite_study_is_read_and_left_as_it_was(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'a b%.db'}"
    _fill(optuna.create_study(study_name="s", storage=url, direction="maximize"))
    before = hashlib.sha256((tmp_path / "a b%.db").read_bytes()).hexdigest()
    (tmp_path / "conf.yml").write_text(yaml.safe_dump({ENV_ID: ENTRY}), encoding="utf-8")
    assert tuned_main(_study_args(url, conf=tmp_path / "conf.yml")) == 0
    assert hashlib.sha256((tmp_path / "a b%.db").read_bytes()).hexdigest() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a b%.db", "conf.yml"]


# 6. and 7. --optimize: a run the study cannot take stops at its first trial, in one line.


def _optimize(folder: Path, policy_kwargs: str, policy: str = "ParamTanhPolicy") -> subprocess.CompletedProcess[str]:
    entry = {"n_timesteps": 300, "policy": policy, "learning_starts": 250, "policy_kwargs": policy_kwargs}
    (folder / "run.yml").write_text(yaml.safe_dump({ENV_ID: entry}), encoding="utf-8")
    args = [sys.executable, "-m", "rl_zoo3.train", "--algo", "td3", "--env", ENV_ID, "--conf-file", "run.yml"]
    args += ["--gym-packages", "sb3_paramact", "--optimize", "--n-trials", "2", "--n-timesteps", "300"]
    args += ["--sampler", "random", "--pruner", "none", "--n-evaluations", "2", "--eval-episodes", "1"]
    args += ["--num-threads", "1", "--no-optim-plots", "--storage", "s.log", "--study-name", "s", "-f", "logs"]
    return subprocess.run(args, cwd=folder, env=ENV, capture_output=True, text=True, timeout=TIMEOUT)


def _states(folder: Path) -> list[tuple[str, dict[str, Any]]]:
    study = optuna.load_study(study_name="s", storage=_journal(folder / "s.log"))
    return [(trial.state.name, trial.params) for trial in study.trials]


@pytest.mark.slow
def test_a_study_resumed_with_the_other_head_stops_in_one_line(tmp_path: Path) -> None:
    _fill(optuna.create_study(study_name="s", storage=_journal(tmp_path / "s.log"), direction="maximize"))
    result = _optimize(tmp_path, "dict(net_arch=[8])", policy="ClassicTanhPolicy")
    assert _refused(result) == (
        "sb3_paramact: error: the study 's' was made with policy ParamTanhPolicy, and this run's policy is "
        "ClassicTanhPolicy: give each policy its own --study-name"
    )
    assert [state for state, _ in _states(tmp_path)] == ["COMPLETE", "COMPLETE", "FAIL"]


@pytest.mark.slow
def test_optimize_refuses_a_k_range_the_space_does_not_fit_before_the_first_trial(tmp_path: Path) -> None:
    result = _optimize(tmp_path, "dict(net_arch=[8], k_range=(0.3, 25))")
    line = _refused(result)
    assert line.startswith("sb3_paramact: error: the head's search space does not fit policy_kwargs k_range (0.3, 25)")
    assert "k_min at least 1.175e-38 and below the smallest k_init searched (0.25)" in line
    assert _states(tmp_path) == [("FAIL", {})]  # nothing drawn, nothing trained


@pytest.mark.parametrize("k_range", [[0.3, 25.0], [0.25, 25.0], [0.0, 25.0], 0.3, "0.1, 25"])
def test_the_head_space_check_comes_before_any_draw(k_range: Any) -> None:
    trial = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0)).ask()
    settings = {"policy": "ParamTanhPolicy", "policy_kwargs": {"k_range": k_range}}
    with pytest.raises(tuning.StudyRefused, match=r"does not fit policy_kwargs k_range .*k_init searched \(0.25\)"):
        tuning.sample_params("td3", tuning.base_sampler("td3"), trial, 1, 1, _args(), settings)
    assert trial.params == {}


@pytest.mark.parametrize("policy_kwargs", [{}, {"k_range": [0.2, 25.0]}, {"k_range": (1e-3, 3.0)}])
def test_the_head_space_check_lets_a_fitting_k_range_through(policy_kwargs: dict[str, Any]) -> None:
    tuning.check_head_space(policy_kwargs)
