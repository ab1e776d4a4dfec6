"""The command line as a new user types it: whole option names only, a hint for ``--seed``."""

from __future__ import annotations

import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

import sb3_paramact
from sb3_paramact import cli
from sb3_paramact.common.extras import EXTRA_OF_MODULE
from sb3_paramact.experiments.adapt import command as adapt_command
from sb3_paramact.experiments.compare import command as compare_command
from sb3_paramact.export import command as export_command
from sb3_paramact.zoo import hyperparams_command
from tests.blocking import run_command_without, run_without

Main = Callable[[list[str] | None], int]

# (command's main, arguments with a prefix of one of its long options, the option it abbreviates); an
# unknown env stops compare and adapt before training where the prefix is taken
ABBREVIATED: list[tuple[Main, list[str], str]] = [
    (compare_command.main, ["--envs", "NoSuchEnv-v0", "--out", "unused", "--n-time", "500"], "--n-timesteps"),
    (adapt_command.main, ["--env", "NoSuchEnv-v0", "--out", "unused", "--adapt-st", "5"], "--adapt-steps"),
    (export_command.main, ["m.zip", "--format", "onnx", "--out", "a.onnx", "--activation"], "--activation-params"),
    (hyperparams_command.main, ["--li"], "--list"),
]


def _exit_code(main: Main, argv: list[str]) -> int:
    with pytest.raises(SystemExit) as raised:
        main(argv)
    return int(raised.value.code or 0)


@pytest.mark.parametrize(("main", "argv", "option"), ABBREVIATED, ids=["compare", "adapt", "export", "hyperparams"])
def test_a_prefix_of_an_option_is_refused(
    main: Main,
    argv: list[str],
    option: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    assert _exit_code(main, argv) == 2
    abbreviation = next(arg for arg in argv if arg.startswith("--") and option.startswith(arg) and arg != option)
    assert f"unrecognized arguments: {abbreviation}" in capsys.readouterr().err


@pytest.mark.parametrize("main", [compare_command.main, adapt_command.main], ids=["compare", "adapt"])
@pytest.mark.parametrize("argv", [["--seed", "3"], ["--seed=3"], ["--seed"]])
def test_seed_is_answered_with_the_seeds_hint(
    main: Main, argv: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    env = "--envs" if main is compare_command.main else "--env"
    # an unknown env, so that a --seed read as --seeds stops before training
    assert _exit_code(main, [*argv, env, "NoSuchEnv-v0", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "--seed is not an option" in err and "--seeds 3," in err
    assert "Traceback" not in err


def test_the_top_level_command_takes_no_prefix(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["comp"]) == 2
    assert "unknown command 'comp'" in capsys.readouterr().err


def test_no_command_prints_the_usage_to_stderr_and_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main([]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "usage: sb3-paramact" in err and "a command is required" in err
    assert cli.main(["--help"]) == 0
    assert "usage: sb3-paramact" in capsys.readouterr().out


def test_version_is_the_package_version_written_once() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "sb3_paramact.cli", "--version"], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == f"sb3-paramact {sb3_paramact.__version__}"
    pyproject = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text(encoding="utf-8")
    assert re.search(r'^dynamic = \["version"\]', pyproject, re.M)
    assert not re.search(r"^version = ['\"]", pyproject, re.M)
    assert re.search(r'^version = \{ attr = "sb3_paramact.__version__" \}', pyproject, re.M)


def test_help_texts_and_the_compare_page_name_every_algorithm_a_command_takes() -> None:
    from sb3_paramact.zoo.command import zoo_caps_algos
    from sb3_paramact.zoo.settings import KNOWN_ALGOS

    zoo_line = next(line for line in cli._usage().splitlines() if line.strip().startswith("zoo"))
    assert all(name in zoo_line for name in zoo_caps_algos())
    description = adapt_command.build_parser().description or ""
    assert all(algo in description.lower() for algo in adapt_command.BASE_ALGOS)  # "CrossQ" is no upper case
    readme = (Path(__file__).resolve().parents[1] / "docs" / "compare.md").read_text(encoding="utf-8")
    algo_row = next(line for line in readme.splitlines() if line.startswith("| `--envs`, `--algo`"))
    assert all(f"`{algo}`" in algo_row for algo in KNOWN_ALGOS)


def test_every_caps_algorithm_imports_from_the_package() -> None:
    from sb3_paramact import CAPSSAC, CAPSTQC
    from sb3_paramact.caps.sac import CAPSSAC as SAC_CLASS
    from sb3_paramact.caps.tqc import CAPSTQC as TQC_CLASS

    assert CAPSSAC is SAC_CLASS and CAPSTQC is TQC_CLASS
    assert "CAPSSAC" in sb3_paramact.__all__


def test_without_sb3_contrib_the_package_imports_and_capstqc_names_the_extra() -> None:
    code = (
        "import sb3_paramact\n"
        "from sb3_paramact import CAPSSAC\n"
        "try:\n    from sb3_paramact import CAPSTQC\n"
        "except ModuleNotFoundError as error:\n    print('refused:', error)\n"
    )
    result = run_without(["sb3_contrib"], code)
    assert result.returncode == 0, result.stderr
    assert "refused: CAPSTQC needs sb3_contrib: pip install 'sb3-paramact[contrib]'" in result.stdout


TINY_COMPARE = [
    "compare", "--variants", "param", "--seeds", "0,", "--n-timesteps", "200", "--set", "learning_starts=50",
    "--eval-freq", "100", "--eval-episodes", "1", "--trials", "1", "--episodes", "1", "--max-steps", "20",
    "--workers", "1", "--out", "out",
]  # fmt: skip
TINY_ADAPT = [
    "adapt", "--preset", "quick", "--variants", "param", "--seeds", "0,", "--n-timesteps", "200",
    "--set", "learning_starts=50", "--adapt-steps", "20", "--eval-every", "10", "--max-steps", "20",
    "--workers", "1", "--gain", "0.5", "--out", "out",
]  # fmt: skip
ZOO_TRAIN = ["zoo", "train", "--algo", "caps_td3", "--env", "Pendulum-v1", "-n", "100"]

# (packages missing, command line, extra the hint names)
MISSING_EXTRAS: list[tuple[list[str], list[str], str]] = [
    (["tensorboard"], TINY_COMPARE, "experiments"),
    (["scipy"], TINY_COMPARE, "experiments"),
    (["scipy"], TINY_ADAPT, "experiments"),
    (["rl_zoo3"], ZOO_TRAIN, "zoo"),
    (["requests"], ["zoo", "enjoy", "--algo", "caps_td3", "--env", "Pendulum-v1", "-f", "logs"], "zoo"),
]


@pytest.mark.parametrize(
    ("blocked", "argv", "extra"),
    MISSING_EXTRAS,
    ids=["compare-tensorboard", "compare-scipy", "adapt-scipy", "zoo-rl_zoo3", "enjoy-requests"],
)
def test_a_missing_extra_is_one_line_with_the_pip_command(
    blocked: list[str], argv: list[str], extra: str, tmp_path: Path
) -> None:
    result = run_command_without(blocked, argv, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().splitlines() == [
        f"sb3-paramact {argv[0]}: error: this command needs {blocked[0]}: pip install 'sb3-paramact[{extra}]' "
        f"(from a clone: pip install -e '.[{extra}]')"
    ]
    assert not (tmp_path / "out" / "records").exists() and not (tmp_path / "logs").exists()  # nothing trained


@pytest.mark.parametrize("argv", [["adapt", "--help"], ["zoo", "--help"]])
def test_help_needs_no_extra(argv: list[str]) -> None:
    result = run_command_without(["scipy", "rliable", "rl_zoo3", "sb3_contrib"], argv)
    assert result.returncode == 0, result.stderr
    assert "usage: sb3-paramact" in result.stdout


def test_the_extras_map_names_the_extras_of_pyproject() -> None:
    tomllib = pytest.importorskip("tomllib")
    pyproject = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text(encoding="utf-8"))
    extras = pyproject["project"]["optional-dependencies"]
    # A module whose distribution has another name: mlflow comes with mlflow-skinny.
    distribution = {"mlflow": "mlflow_skinny"}
    for module, extra in EXTRA_OF_MODULE.items():
        # a name or one of its extras: Box2D comes with gymnasium[box2d]
        names = [name for requirement in extras[extra] for name in re.split(r"[\[\],<>=; ]", requirement)]
        wanted = distribution.get(module, module).lower()
        assert wanted in [name.replace("-", "_").lower() for name in names], (module, extra)


def test_the_zoo_usage_names_are_the_algorithms_it_adds() -> None:
    from sb3_paramact.zoo.command import ZOO_ALGO_NAMES, zoo_caps_algos

    assert sorted(ZOO_ALGO_NAMES) == sorted(zoo_caps_algos())


@pytest.mark.parametrize("argv", [["hyperparams", "--list"], ["--help"]], ids=["command", "top-level"])
def test_a_reader_that_closes_early_ends_the_command_quietly_with_the_sigpipe_status(argv: list[str]) -> None:
    process = subprocess.Popen(
        [sys.executable, "-m", "sb3_paramact", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    assert process.stdout is not None and process.stderr is not None
    process.stdout.close()  # the reader is gone before the command writes its first line
    error = process.stderr.read().decode()
    assert process.wait(timeout=60) == 141, error
    assert "Traceback" not in error and "BrokenPipeError" not in error, error
