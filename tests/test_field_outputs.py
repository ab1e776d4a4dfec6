"""What ``compare`` writes for other tools: rl-zoo3's run folders (read by ``rl_zoo3.plots`` in a subprocess),
TensorBoard HParams (read back from the event files), and records that follow the published JSON Schema."""

from __future__ import annotations

import copy
import functools
import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from stable_baselines3.common.monitor import load_results
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensorboard.plugins.hparams import plugin_data_pb2

from sb3_paramact.experiments.adapt.adapt_config import CONTROL_ARMS, FINE_TUNING_ARMS
from sb3_paramact.experiments.common.records import SCHEMA, open_compare_store, sha256
from sb3_paramact.experiments.compare.command import main
from sb3_paramact.experiments.compare.field_outputs import EVALUATIONS_FILE, HPARAM_METRICS, MONITOR_FILE

ROOT = Path(__file__).resolve().parents[1]
SCHEMA_FILE = ROOT / "docs" / "record-schema.json"
COMMITTED = sorted((ROOT / "results").glob("*/records/*.json"))
STEPS, EVAL_FREQ, EVAL_EPISODES, MAX_STEPS = 400, 200, 2, 60
# Two seeds: rl-zoo3's plot_from_file needs more than one trial per variant; 400 steps: two Pendulum episodes.
GRID = [
    "--preset", "quick",
    "--seeds", "2",
    "--n-timesteps", str(STEPS),
    "--trials", "1",
    "--episodes", "1",
    "--max-steps", str(MAX_STEPS),
    "--eval-freq", str(EVAL_FREQ),
    "--eval-episodes", str(EVAL_EPISODES),
    "--set", "learning_starts=100",
    "--set", "policy_kwargs={net_arch: [8]}",
    "--bootstrap-reps", "200",
    "--workers", "1",
]  # fmt: skip
VARIANTS = ("param", "classic")


@pytest.fixture(scope="module", params=["sb3", "stacked"])
def grid(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny grid's output folder, trained by each engine."""
    out = tmp_path_factory.mktemp(f"grid-{request.param}")
    assert main([*GRID, "--engine", request.param, "--out", str(out)]) == 0
    return out


def _records(out: Path) -> list[dict[str, Any]]:
    records = open_compare_store(out).records()
    assert len(records) == 2 * len(VARIANTS)
    return records


def _zoo_folder(record: dict[str, Any]) -> str:
    config = record["config"]
    return f"zoo/{config['variant']}/{config['algo']}/{record['run_id']}"


def _plot(module: str, *argv: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run(
        [sys.executable, "-m", f"rl_zoo3.plots.{module}", *argv], capture_output=True, text=True, cwd=cwd, env=env
    )


def test_each_run_s_record_vouches_for_its_evaluations_and_monitor_files(grid: Path) -> None:
    store = open_compare_store(grid)
    for record in _records(grid):
        folder = _zoo_folder(record)
        assert {f"{folder}/{EVALUATIONS_FILE}", f"{folder}/{MONITOR_FILE}"} <= set(record["files"])
        assert store.verify(record["run_id"]) is None
        with np.load(grid / folder / EVALUATIONS_FILE) as data:
            timesteps, results, lengths = data["timesteps"], data["results"], data["ep_lengths"]
        curve = record["curve"]
        assert timesteps.tolist() == [point["timestep"] for point in curve] == [0, EVAL_FREQ, STEPS]
        assert results.shape == lengths.shape == (len(curve), EVAL_EPISODES)
        np.testing.assert_allclose(results.mean(axis=1), [point["mean"] for point in curve], rtol=1e-12)
        np.testing.assert_allclose(results.std(axis=1), [point["std"] for point in curve], rtol=1e-12)
        assert (lengths == MAX_STEPS).all()  # Pendulum runs 200 steps; evaluations are cut at --max-steps
        episodes = load_results(str(grid / folder))
        assert episodes["l"].tolist() == [200, 200]  # the two whole training episodes of 400 steps
        header = json.loads((grid / folder / MONITOR_FILE).read_text().splitlines()[0][1:])
        assert header["env_id"] == "Pendulum-v1"


def test_a_record_whose_evaluations_disagree_with_its_curve_is_damaged(grid: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(grid, out)
    record = _records(out)[0]
    relative = f"{_zoo_folder(record)}/{EVALUATIONS_FILE}"
    with np.load(out / relative) as data:
        arrays = {key: data[key] for key in data.files}
    arrays["results"] = arrays["results"] + 1.0
    with open(out / relative, "wb") as handle:
        np.savez(handle, **arrays)
    # A consistent forgery of the checksums: only the cross-check of the numbers can catch it.
    record["files"][relative] = sha256((out / relative).read_bytes())
    body = {key: value for key, value in record.items() if key != "checksum"}
    record["checksum"] = sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode())
    (out / "records" / f"{record['run_id']}.json").write_text(json.dumps(record))
    damage = open_compare_store(out).verify(record["run_id"])
    assert damage is not None and "is not that of" in damage.reason and EVALUATIONS_FILE in damage.reason


def test_rl_zoo3_s_all_plots_and_plot_from_file_read_the_grid(grid: Path, tmp_path: Path) -> None:
    folders = [str(grid / "zoo" / variant) for variant in VARIANTS]
    argv = ["-a", "ddpg", "-e", "Pendulum-v1", "-f", *folders, "-l", *VARIANTS, "--no-display", "--no-million"]
    done = _plot("all_plots", *argv, "-o", str(tmp_path / "post"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    with open(tmp_path / "post.pkl", "rb") as handle:  # the file all_plots has just written
        post = pickle.load(handle)["Pendulum-v1"]
    for variant in VARIANTS:
        runs = [r for r in _records(grid) if r["config"]["variant"] == variant]
        curves = np.array([[point["mean"] for point in run["curve"]] for run in runs])
        assert post[f"DDPG-{variant}"]["timesteps"].tolist() == [0, EVAL_FREQ, STEPS]
        np.testing.assert_allclose(post[f"DDPG-{variant}"]["mean"], curves.mean(axis=0), rtol=1e-12)
    done = _plot("plot_from_file", "-i", str(tmp_path / "post.pkl"), "-o", str(tmp_path / "fig"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "keys: ['DDPG-param', 'DDPG-classic']" in done.stdout


PLOT_TRAIN_LINES = """
import json, sys
from matplotlib import pyplot as plt
from rl_zoo3.plots.plot_train import plot_train
sys.argv = ["plot_train", *sys.argv[1:]]
plot_train()
print(json.dumps({line.get_label(): line.get_ydata().tolist() for line in plt.gca().get_lines()}))
"""


def test_rl_zoo3_s_plot_train_reads_each_run_s_monitor_file(grid: Path, tmp_path: Path) -> None:
    argv = ["-a", "ddpg", "-e", "Pendulum-v1", "-f", str(grid / "zoo" / "param"), "-w", "1"]
    done = _plot("plot_train", *argv, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    env = {**os.environ, "MPLBACKEND": "Agg"}
    done = subprocess.run([sys.executable, "-c", PLOT_TRAIN_LINES, *argv], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    lines = json.loads(done.stdout.splitlines()[-1])
    runs = [r for r in _records(grid) if r["config"]["variant"] == "param"]
    assert sorted(lines) == sorted(run["run_id"] for run in runs)
    for run in runs:
        rewards = load_results(str(grid / _zoo_folder(run)))["r"].tolist()
        np.testing.assert_allclose(lines[run["run_id"]], rewards)


def _hparams(run_folder: Path) -> tuple[EventAccumulator, dict[str, Any], list[str]]:
    events = EventAccumulator(str(run_folder), size_guidance={"scalars": 0})
    events.Reload()
    content = events.PluginTagToContent("hparams")
    start = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"])
    experiment = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/experiment"])
    hparams = start.session_start_info.hparams
    values = {key: getattr(value, str(value.WhichOneof("kind"))) for key, value in hparams.items()}
    metrics = [info.name.tag for info in experiment.experiment.metric_infos]
    return events, values, metrics


def test_each_run_logs_its_settings_and_test_score_as_tensorboard_hparams(grid: Path) -> None:
    for record in _records(grid):
        config, settings = record["config"], record["config"]["settings"]
        events, values, metrics = _hparams(grid / "tb" / f"{record['run_id']}_1")
        assert metrics == list(HPARAM_METRICS)
        assert values["variant"] == config["variant"] and values["seed"] == config["seed"]
        assert values["engine"] == config.get("engine", "sb3")
        assert values["learning_rate"] == settings["learning_rate"] and values["policy"] == settings["policy"]
        assert json.loads(values["policy_kwargs"]) == settings["policy_kwargs"]
        for metric, field in zip(HPARAM_METRICS, ("test_mean_reward", "best_eval_mean"), strict=True):
            (last,) = events.Scalars(metric)  # the metric is a scalar too, as the HParams tab needs
            assert last.step == STEPS and last.value == pytest.approx(record[field], rel=1e-6)


@functools.cache
def _validator() -> Any:
    """The schema's validator, checked and built once: a check per record made the committed records' test slow."""
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads(SCHEMA_FILE.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    return jsonschema.Draft202012Validator(schema)


def _errors(record: dict[str, Any]) -> list[str]:
    return [f"{list(error.path)}: {error.message}" for error in _validator().iter_errors(record)]


def test_the_schema_is_of_the_records_own_version() -> None:
    schema = json.loads(SCHEMA_FILE.read_text())
    assert schema["properties"]["schema"]["const"] == SCHEMA
    assert schema["$id"].endswith(f":{SCHEMA}")


def test_every_committed_record_follows_the_published_schema() -> None:
    kinds = {json.loads(path.read_text())["kind"] for path in COMMITTED}
    assert len(COMMITTED) >= 300 and kinds == {"compare-run", "adapt-cell"}
    bad = {path.relative_to(ROOT).as_posix(): _errors(json.loads(path.read_text())) for path in COMMITTED}
    assert {path: errors for path, errors in bad.items() if errors} == {}


def test_the_schema_names_every_arm_adapt_can_run() -> None:
    arms = json.loads(SCHEMA_FILE.read_text())["$defs"]["adapt-cell"]["properties"]["arm"]["enum"]
    assert sorted(arms) == sorted(["baseline", *FINE_TUNING_ARMS, *CONTROL_ARMS])


def test_every_committed_compare_record_still_verifies() -> None:
    folders = sorted({path.parents[1] for path in COMMITTED if json.loads(path.read_text())["kind"] == "compare-run"})
    damaged = []
    for folder in folders:
        store = open_compare_store(folder)
        damaged += [str(store.verify(run_id)) for run_id in store.run_ids() if store.verify(run_id) is not None]
    assert folders and damaged == []


def test_the_grid_s_new_records_follow_the_published_schema(grid: Path) -> None:
    for record in _records(grid):
        assert _errors(record) == []


def _without_curve(record: dict[str, Any]) -> None:
    del record["curve"]


def _text_reward(record: dict[str, Any]) -> None:
    record["episodes"][0]["reward"] = "-120.5"


def _next_schema(record: dict[str, Any]) -> None:
    record["schema"] = SCHEMA + 1


def _short_checksum(record: dict[str, Any]) -> None:
    record["files"] = {name: digest[:10] for name, digest in record["files"].items()}


@pytest.mark.parametrize("damage", [_without_curve, _text_reward, _next_schema, _short_checksum])
def test_the_schema_refuses_a_record_that_breaks_it(damage: Any) -> None:
    path = next(path for path in COMMITTED if json.loads(path.read_text())["kind"] == "compare-run")
    record = copy.deepcopy(json.loads(path.read_text()))
    assert _errors(record) == []
    damage(record)
    assert _errors(record) != []
