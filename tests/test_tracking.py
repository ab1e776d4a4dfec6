"""``compare --track``: each finished record logged once to MLflow's local file store; ``zoo train --track``."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest

from sb3_paramact.experiments.compare.command import grid_command, main
from sb3_paramact.experiments.compare.tracking import CHECKSUM_TAG, CURVE_METRIC, RUN_ID_TAG, record_params
from tests.blocking import run_command_without

TINY = [
    "--seeds", "2",
    "--variants", "param",
    "--n-timesteps", "200",
    "--trials", "1",
    "--episodes", "1",
    "--max-steps", "30",
    "--eval-freq", "100",
    "--eval-episodes", "1",
    "--set", "learning_starts=100",
    "--set", "policy_kwargs={net_arch: [8]}",
    "--bootstrap-reps", "100",
    "--workers", "1",
]  # fmt: skip


@pytest.fixture(autouse=True)
def _file_store(monkeypatch: pytest.MonkeyPatch) -> None:
    # MLflow 3 refuses its file store (in maintenance) unless asked: the tests need no database.
    monkeypatch.setenv("MLFLOW_ALLOW_FILE_STORE", "true")


def _client(uri: str) -> Any:
    """MLflow's client of ``uri``; the test is skipped where mlflow is not installed (the dev group has it)."""
    return pytest.importorskip("mlflow.tracking").MlflowClient(tracking_uri=uri)


def _runs(uri: str, experiment: str) -> list[Any]:
    client = _client(uri)
    found = client.get_experiment_by_name(experiment)
    return [] if found is None else client.search_runs([found.experiment_id])


def test_each_finished_record_is_logged_once_with_its_params_metrics_curve_and_file(tmp_path: Path) -> None:
    out, uri = tmp_path / "grid", f"file://{tmp_path / 'mlruns'}"
    _client(uri)
    argv = [*TINY, "--out", str(out), "--track", f"mlflow:{uri}"]
    assert main(argv) == 0
    records = {p.stem: json.loads(p.read_text()) for p in (out / "records").glob("*.json")}
    runs = _runs(uri, "grid")  # the experiment is named after the output folder
    assert len(records) == 2 and sorted(run.data.tags[RUN_ID_TAG] for run in runs) == sorted(records)
    client = _client(uri)
    for run in runs:
        record = records[run.data.tags[RUN_ID_TAG]]
        assert run.info.status == "FINISHED" and run.data.tags[CHECKSUM_TAG] == record["checksum"]
        assert run.data.params == record_params(record)
        assert run.data.params["settings.policy_kwargs.net_arch"] == "[8]"
        assert run.data.params["seed"] == str(record["config"]["seed"])
        metrics = run.data.metrics
        assert metrics["test_mean_reward"] == pytest.approx(record["test_mean_reward"])
        assert metrics["best_eval_mean"] == pytest.approx(record["best_eval_mean"])
        caps_sm = [e["caps_sm"] for e in record["episodes"]]
        assert metrics["caps_sm"] == pytest.approx(sum(caps_sm) / len(caps_sm))
        curve = client.get_metric_history(run.info.run_id, CURVE_METRIC)
        assert [(m.step, m.value) for m in sorted(curve, key=lambda m: m.step)] == [
            (p["timestep"], pytest.approx(p["mean"])) for p in record["curve"]
        ]
        assert len(record["curve"]) >= 2
        (artifact,) = client.list_artifacts(run.info.run_id)
        local = client.download_artifacts(run.info.run_id, artifact.path, str(tmp_path / "down"))
        assert json.loads(Path(local).read_text()) == record

    # The rerun reuses both records, and a third seed is trained: only its record is logged.
    assert main(argv) == 0
    assert len(_runs(uri, "grid")) == 2
    assert main([*argv[:-2], "--seeds", "3", "--track", f"mlflow:{uri}", "--track-experiment", "named"]) == 0
    assert len(_runs(uri, "grid")) == 2 and len(_runs(uri, "named")) == 3
    # --track does not change the grid's command line in the report: a rebuild without it writes the same report.
    (command,) = [line for line in (out / "report.md").read_text().splitlines() if line.startswith("- command:")]
    assert "--seeds 3" in command and "--track" not in command


def test_a_record_reused_from_an_untracked_run_is_logged_by_report_only(tmp_path: Path) -> None:
    out, uri = tmp_path / "grid", f"file://{tmp_path / 'mlruns'}"
    _client(uri)
    assert main([*TINY, "--seeds", "1", "--out", str(out)]) == 0
    assert main([*TINY, "--seeds", "1", "--out", str(out), "--report-only", "--track", f"mlflow:{uri}"]) == 0
    assert len(_runs(uri, "grid")) == 1


@pytest.mark.parametrize(
    ("track", "blocked", "message"),
    [
        ("mlflow", "mlflow", "--track mlflow needs mlflow: pip install 'sb3-paramact[tracking]'"),
        ("wandb:proj", "wandb", "--track wandb needs wandb: pip install wandb"),
    ],
)
def test_a_missing_tracking_package_is_one_line_before_training(
    tmp_path: Path, track: str, blocked: str, message: str
) -> None:
    argv = ["compare", *TINY, "--out", str(tmp_path / "grid"), "--track", track]
    result = run_command_without([blocked], argv, cwd=tmp_path)
    assert result.returncode == 2
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("sb3-paramact compare: error: ") and message in line
    assert not (tmp_path / "grid" / "records").exists()


def test_params_are_flat_strings_within_mlflow_s_limits() -> None:
    settings = {"policy_kwargs": {"net_arch": [8, 8]}, "env_kwargs": {}, "note": "x" * 9000}
    record = {"config": {"seed": 0, "settings": settings}, "policy_class": "ParamTanhPolicy"}
    params = record_params(record)
    assert params["settings.policy_kwargs.net_arch"] == "[8, 8]" and params["settings.env_kwargs"] == "{}"
    assert params["seed"] == "0" and len(params["settings.note"]) == 6000


def test_the_report_s_command_leaves_out_track() -> None:
    given = ["--preset", "quick", "--track", "mlflow:file:///x", "--track-experiment=e", "--out", "x"]
    assert grid_command(given) == "sb3-paramact compare --preset quick --out x"


def test_a_bad_track_value_names_the_allowed_ones(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main([*TINY, "--track", "neptune"])
    assert stop.value.code == 2
    assert "'neptune' is not one of mlflow, mlflow:URI, wandb, wandb:PROJECT" in capsys.readouterr().err


def test_zoo_train_passes_track_and_the_wandb_options_to_rl_zoo3(tmp_path: Path) -> None:
    # rl-zoo3 parses --track and --wandb-project-name (an unknown option would be a usage error), then imports wandb.
    argv = ["zoo", "train", "--algo", "caps_td3", "--env", "Pendulum-v1", "-n", "100", "-f", str(tmp_path / "logs")]
    result = run_command_without(["wandb"], [*argv, "--track", "--wandb-project-name", "X"], cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    (line,) = [line for line in result.stderr.splitlines() if line.strip()]
    assert line.startswith("sb3-paramact zoo: error: ") and "pip install wandb" in line
    assert "Traceback" not in result.stderr
    unknown = run_command_without(["wandb"], [*argv, "--track", "--wandb-no-such", "X"], cwd=tmp_path)
    assert unknown.returncode == 2 and "unrecognized arguments: --wandb-no-such" in unknown.stderr


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
