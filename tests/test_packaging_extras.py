"""The package requires what its code imports: the plugin alone needs no extra, each extra names its use in one line
with its pip command, the metadata is complete, and ``compare`` writes its per-seed scores as rliable reads them."""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.blocking import run_command_without, run_without

tomllib = pytest.importorskip("tomllib")

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT: dict[str, Any] = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
# What SB3 itself keeps optional, and the packages only the lab's statistics or the tests use.
OPTIONAL = ["matplotlib", "tensorboard", "Box2D", "scipy", "pandas", "rliable", "arch"]


def _names(requirements: list[str]) -> list[str]:
    """The distribution names of ``requirements``, and the extras each asks for (``gymnasium[box2d]``: both)."""
    return [
        name.lower().replace("_", "-")
        for requirement in requirements
        for name in re.split(r"[\[\],<>=~!; ]", requirement.split(";")[0])
        if name and not name[0].isdigit()
    ]


def clone_line(purpose: str, module: str, extra: str) -> str:
    return f"{purpose} needs {module}: pip install 'sb3-paramact[{extra}]' (from a clone: pip install -e '.[{extra}]')"


# -- what the plugin needs -------------------------------------------------------------------------


def test_the_hard_dependencies_leave_out_what_sb3_keeps_optional() -> None:
    names = _names(PYPROJECT["project"]["dependencies"])
    assert names == ["stable-baselines3", "torch", "gymnasium", "numpy", "pyyaml"]
    assert not {"tensorboard", "matplotlib", "box2d", "scipy"} & set(names)


@pytest.mark.slow
def test_the_plugin_trains_and_logs_without_any_optional_package(tmp_path: Path) -> None:
    code = """
import sb3_paramact
from stable_baselines3 import DDPG, SAC, TD3
from sb3_paramact.common.callbacks import ParamActivationCallback

for algo in (DDPG, TD3, SAC):
    model = algo("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), learning_starts=20)
    model.learn(40, callback=ParamActivationCallback(log_freq=10, figure_freq=20, max_episode_steps=5))
print("trained")
"""
    result = run_without(OPTIONAL, code, cwd=tmp_path)  # importing any of them raises ModuleNotFoundError
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().splitlines()[-1] == "trained"


@pytest.mark.slow
def test_the_callback_s_figures_without_matplotlib_name_the_tensorboard_extra(tmp_path: Path) -> None:
    code = f"""
import sb3_paramact
from stable_baselines3 import TD3
from sb3_paramact.common.callbacks import ParamActivationCallback

model = TD3("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8]), tensorboard_log={str(tmp_path)!r})
try:
    model.learn(20, callback=ParamActivationCallback())
except ModuleNotFoundError as error:
    print("refused:", error)
"""
    result = run_without(["matplotlib"], code, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    expected = clone_line("ParamActivationCallback's curves figure", "matplotlib", "tensorboard")
    assert result.stdout.strip().splitlines()[-1] == f"refused: {expected}"


@pytest.mark.slow
@pytest.mark.parametrize(
    ("blocked", "argv", "line"),
    [
        (
            ["Box2D"],
            ["compare", "--preset", "paper-lite", "--envs", "LunarLanderContinuous-v3", "--seeds", "0,", "--out", "o"],
            clone_line("LunarLanderContinuous-v3", "Box2D", "box2d"),
        ),
        (
            ["Box2D"],
            ["adapt", "--env", "LunarLanderContinuous-v3", "--out", "o"],
            clone_line("LunarLanderContinuous-v3", "Box2D", "box2d"),
        ),
        (["matplotlib"], ["adapt", "--out", "o"], clone_line("this command", "matplotlib", "experiments")),
        (
            ["matplotlib"],
            ["compare", "--seeds", "0,", "--out", "o"],
            clone_line("this command", "matplotlib", "experiments"),
        ),
    ],
    ids=["compare-box2d", "adapt-box2d", "adapt-matplotlib", "compare-matplotlib"],
)
def test_a_command_missing_a_task_s_or_a_figure_s_package_says_so_in_one_line(
    blocked: list[str], argv: list[str], line: str, tmp_path: Path
) -> None:
    result = run_command_without(blocked, argv, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().splitlines() == [f"sb3-paramact {argv[0]}: error: {line}"]
    assert not (tmp_path / "o" / "records").exists()  # nothing trained


@pytest.mark.slow
def test_compare_runs_without_rliable(tmp_path: Path) -> None:
    argv = [
        "compare", "--variants", "param", "--seeds", "0,", "--n-timesteps", "100", "--set", "learning_starts=50",
        "--set", "policy_kwargs={net_arch: [8]}", "--eval-freq", "50", "--eval-episodes", "1", "--trials", "1",
        "--episodes", "1", "--max-steps", "10", "--workers", "1", "--bootstrap-reps", "50", "--out", "out",
    ]  # fmt: skip
    result = run_command_without(["rliable", "arch", "pandas"], argv, cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "out" / "report.md").is_file() and (tmp_path / "out" / "scores.npz").is_file()


# -- the extras and the metadata ---------------------------------------------------------------------


def test_no_extra_requires_what_no_code_imports() -> None:
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert not {"rliable", "arch", "pandas"} & {name for deps in extras.values() for name in _names(deps)}
    assert set(_names(extras["experiments"])) == {"scipy", "tensorboard", "matplotlib", "gymnasium", "box2d"}
    assert set(_names(extras["tensorboard"])) == {"tensorboard", "matplotlib"}
    assert _names(extras["box2d"]) == ["gymnasium", "box2d"]


def test_the_test_and_lint_tools_are_a_dependency_group_not_an_extra() -> None:
    extras = PYPROJECT["project"]["optional-dependencies"]
    tools = {"pytest", "pytest-timeout", "pytest-xdist", "ruff", "mypy", "types-pyyaml"}
    assert "tests" not in extras and not tools & {name for deps in extras.values() for name in _names(deps)}
    assert tools <= set(_names(PYPROJECT["dependency-groups"]["dev"]))
    assert "rliable" in _names(PYPROJECT["dependency-groups"]["dev"])  # the tests read scores.npz with it


def test_the_ci_runs_the_readme_s_test_command() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    (setup,) = [line for line in readme.splitlines() if "python -m pytest" in line]
    command = setup[setup.index("python -m pytest") :]
    assert command.startswith("python -m pytest -q -n auto")  # every core: the suite takes half the time on two
    assert ci.rstrip().splitlines()[-1] == command


def test_the_ci_installs_every_extra_and_the_dev_group() -> None:
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    (install,) = [line for line in ci.splitlines() if "pip install" in line and " -e " in line]
    given = re.search(r"\.\[([\w,]+)\]", install)
    assert given is not None and set(given.group(1).split(",")) == set(PYPROJECT["project"]["optional-dependencies"])
    assert "--group dev" in install


def test_the_metadata_has_the_licence_the_addresses_and_sb3_s_classifiers() -> None:
    project = PYPROJECT["project"]
    licence = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert project["license"] == "MIT" and licence.startswith("MIT License\n")
    assert "Copyright (c) 2026 sb3-paramact contributors" in licence
    assert project["license-files"] == ["LICENSE"]
    assert set(project["urls"]) == {"Homepage", "Documentation", "Changelog"}
    assert project["urls"]["Changelog"].endswith("/CHANGELOG.md")
    assert project["urls"]["Documentation"].endswith("/docs")
    from importlib.metadata import metadata

    sb3 = metadata("stable_baselines3").get_all("Classifier") or []
    assert set(sb3) <= set(project["classifiers"])
    assert f"Programming Language :: Python :: {sys.version_info.major}.{sys.version_info.minor}" in sb3


# -- the scores for rliable ----------------------------------------------------------------------------------

#: rliable's bootstrap repetitions in these tests; the tolerance is the Monte-Carlo error of that many.
RLIABLE_REPS = 2_000


def _summary(seeds: list[int], scores: list[float]) -> dict[str, Any]:
    return {"seeds": seeds, "seed_scores": scores}


def test_the_score_table_has_a_row_per_seed_on_every_task_and_a_column_per_task() -> None:
    from sb3_paramact.experiments.compare.scores import score_table

    summaries = {
        "A-v0": {"variants": {"param": _summary([2, 0, 1], [2.0, 0.0, 1.0]), "classic": _summary([0], [5.0])}},
        "B-v0": {"variants": {"param": _summary([0, 2], [10.0, 12.0])}},
    }
    arrays, index = score_table(summaries)
    assert list(arrays) == ["param"] and arrays["param"].tolist() == [[0.0, 10.0], [2.0, 12.0]]
    assert index["tasks"] == ["A-v0", "B-v0"] and index["seeds"] == {"param": [0, 2]}
    assert index["left_out"] == {"classic": "no runs on B-v0", "param": "seeds [1] have no run on every task"}


def test_the_score_file_is_the_same_bytes_each_time_and_numpy_reads_it() -> None:
    import io

    import numpy as np

    from sb3_paramact.experiments.compare.scores import npz_bytes

    arrays = {"param": np.arange(6.0).reshape(3, 2), "classic": np.ones((2, 2))}
    first = npz_bytes(arrays)
    assert npz_bytes(arrays) == first
    loaded = dict(np.load(io.BytesIO(first)))
    assert list(loaded) == ["param", "classic"] and all(np.array_equal(loaded[k], arrays[k]) for k in arrays)


@pytest.mark.slow
def test_rliable_reads_the_scores_of_a_rebuilt_report_interval_for_interval(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A committed report rebuilt with --report-only: report.md and summary.json stay byte for byte, and rliable's
    IQM intervals on scores.npz are the report's own, within the Monte-Carlo error of rliable's repetitions."""
    import json
    import shutil

    import numpy as np

    rly = pytest.importorskip("rliable.library")
    metrics = pytest.importorskip("rliable.metrics")
    from sb3_paramact.experiments.compare.command import main
    from sb3_paramact.experiments.stats import iqm_interval

    committed = ROOT / "results" / "quick-sac"  # 3 variants x 5 seeds; rebuilt as /work/tools/rebuild.sh does
    shutil.copytree(committed, tmp_path / "results" / "quick-sac")
    monkeypatch.chdir(tmp_path)
    argv = ["--preset", "quick", "--algo", "sac", "--variants", "param", "classic", "mlp"]
    assert main([*argv, "--out", "results/quick-sac", "--report-only"]) == 0
    out = tmp_path / "results" / "quick-sac"
    for name in ("report.md", "summary.json", "runs.jsonl", "episodes.csv"):
        assert (out / name).read_bytes() == (committed / name).read_bytes(), name

    index = json.loads((out / "scores.json").read_text(encoding="utf-8"))
    scores = dict(np.load(out / "scores.npz"))
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert index["tasks"] == list(summary) and sorted(scores) == ["classic", "mlp", "param"]
    # Seeded, so that the test does not flake; the tolerance holds for any seed.
    points, intervals = rly.get_interval_estimates(
        scores,
        lambda s: np.array([metrics.aggregate_iqm(s)]),
        reps=RLIABLE_REPS,
        random_state=np.random.RandomState(0),
    )
    for column, task in enumerate(index["tasks"]):
        for variant, array in scores.items():
            reported = summary[task]["variants"][variant]
            assert index["seeds"][variant] == sorted(reported["seeds"])
            point, low, high, _ = reported["iqm"]  # the report's bootstrap: enumerated exactly for 5 seeds
            tolerance = iqm_interval(array[:, column], reps=RLIABLE_REPS).error + 1e-9 * abs(point)
            assert points[variant][0] == pytest.approx(point, rel=1e-11)  # summary.json keeps 12 digits
            assert abs(intervals[variant][0, 0] - low) <= tolerance, (variant, intervals[variant], low, tolerance)
            assert abs(intervals[variant][1, 0] - high) <= tolerance, (variant, intervals[variant], high, tolerance)


def test_the_zoo_extra_installs_what_the_rl_zoo3_page_s_commands_use() -> None:
    page = (ROOT / "docs" / "rl-zoo3.md").read_text(encoding="utf-8")
    assert "-tb runs/tb" in page and 'pip install -e ".[zoo]"' in page
    assert {"rl-zoo3", "tensorboard", "seaborn"} <= set(_names(PYPROJECT["project"]["optional-dependencies"]["zoo"]))
