"""``compare --track``: log each finished run's record to MLflow or Weights & Biases, once.

Each record becomes one tracked run named by its run id: the settings as params, the test mean reward, the best
evaluation and the action smoothness as metrics, the checkpoint curve as a metric series (step = timestep) and
the record file as an artifact. The driver logs after the grid, so every backend and engine is tracked alike.
A record already logged (same run id and checksum) is not logged again: MLflow's runs are looked up by tag,
W&B's in a list of logged checksums under ``<out>/tracking/``.
"""

from __future__ import annotations

import importlib
import json
import re
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from sb3_paramact.common.extras import MissingExtraError, import_extra

TRACKERS: tuple[str, ...] = ("mlflow", "wandb")
"""The values of ``--track`` before the optional ``:URI`` (MLflow) or ``:PROJECT`` (W&B)."""

RUN_ID_TAG = "sb3_paramact.run_id"
CHECKSUM_TAG = "sb3_paramact.checksum"
CURVE_METRIC = "eval_mean_reward"
"""The checkpoint curve's metric: the mean evaluation reward at each step (the timestep)."""

#: MLflow's limits on a param's value and on a key's length (``mlflow.utils.validation``).
PARAM_VALUE_MAX = 6000
KEY_MAX = 250
#: MLflow takes at most this many params in one batch.
PARAMS_PER_BATCH = 100


def parse_track(value: str) -> tuple[str, str | None]:
    """``mlflow``, ``mlflow:URI``, ``wandb`` or ``wandb:PROJECT`` as (tracker, URI or project; None: the default).

    :raises ValueError: naming the allowed values
    """
    kind, _, where = value.partition(":")
    if kind not in TRACKERS:
        raise ValueError(f"--track: {value!r} is not one of mlflow, mlflow:URI, wandb, wandb:PROJECT")
    return kind, where or None


def _key(name: str) -> str:
    """A param or metric key MLflow accepts (letters, digits, ``_-. /``), at most :data:`KEY_MAX` long."""
    return re.sub(r"[^\w\-. /]", "_", name)[:KEY_MAX]


def _flatten(prefix: str, value: Any, into: dict[str, str]) -> None:
    if isinstance(value, Mapping) and value:
        for key, item in value.items():
            _flatten(f"{prefix}.{key}" if prefix else str(key), item, into)
    elif isinstance(value, str):
        into[_key(prefix)] = value[:PARAM_VALUE_MAX]
    elif value is None or isinstance(value, bool | int | float):
        into[_key(prefix)] = str(value)
    else:  # lists, empty mappings: one JSON string
        into[_key(prefix)] = json.dumps(value, sort_keys=True, default=str)[:PARAM_VALUE_MAX]


def record_params(record: Mapping[str, Any]) -> dict[str, str]:
    """The run's settings (its ``config``, flattened with dots: ``settings.batch_size``) and its policy class."""
    params: dict[str, str] = {}
    _flatten("", record["config"], params)
    params["policy_class"] = str(record.get("policy_class"))
    return params


def record_metrics(record: Mapping[str, Any]) -> dict[str, float]:
    """The run's test mean reward, best evaluation (and its timestep) and mean smoothness over its test episodes."""
    metrics = {
        "test_mean_reward": float(record["test_mean_reward"]),
        "best_eval_mean": float(record["best_eval_mean"]),
        "best_timestep": float(record["best_timestep"]),
    }
    for key in ("caps_sm", "mean_abs_delta"):
        values = [episode[key] for episode in record["episodes"] if key in episode]
        if values:
            metrics[key] = float(np.mean(values))
    return metrics


def record_curve(record: Mapping[str, Any]) -> list[tuple[int, float]]:
    """The checkpoint curve as (timestep, mean evaluation reward) pairs."""
    return [(int(point["timestep"]), float(point["mean"])) for point in record["curve"]]


def record_tags(record: Mapping[str, Any]) -> dict[str, str]:
    """The tags of a tracked run: the marker (run id and checksum) and the cell (env, variant, seed, algo)."""
    config = record["config"]
    return {
        RUN_ID_TAG: record["run_id"],
        CHECKSUM_TAG: record["checksum"],
        "env_id": str(config["env_id"]),
        "variant": str(config["variant"]),
        "seed": str(config["seed"]),
        "algo": str(config["algo"]),
    }


class Tracker(Protocol):
    """Logs records; :meth:`log` returns False for a record that it logged before."""

    description: str

    def log(self, record: Mapping[str, Any], path: Path) -> bool: ...


class MlflowTracker:
    """One MLflow run per record, in one experiment; a record is logged once (looked up by its checksum tag).

    :param experiment: The experiment's name (created if absent)
    :param uri: The tracking URI (``file:///path/mlruns``, ``http://host:5000``); None: MLflow's default
    """

    def __init__(self, experiment: str, uri: str | None) -> None:
        tracking = import_extra("mlflow.tracking", "tracking", "--track mlflow")
        entities = import_extra("mlflow.entities", "tracking", "--track mlflow")
        self._entities = entities
        self.client = tracking.MlflowClient(tracking_uri=uri)
        found = self.client.get_experiment_by_name(experiment)
        self.experiment_id = found.experiment_id if found else self.client.create_experiment(experiment)
        self.description = f"mlflow experiment {experiment!r} at {self.client.tracking_uri}"
        self._logged = self._logged_checksums()

    def _logged_checksums(self) -> set[str]:
        """The checksums of the records the experiment holds as finished runs."""
        checksums: set[str] = set()
        token = None
        while True:
            page = self.client.search_runs(
                [self.experiment_id], filter_string="attributes.status = 'FINISHED'", page_token=token
            )
            checksums.update(run.data.tags[CHECKSUM_TAG] for run in page if CHECKSUM_TAG in run.data.tags)
            token = page.token
            if not token:
                return checksums

    def log(self, record: Mapping[str, Any], path: Path) -> bool:
        if record["checksum"] in self._logged:
            return False
        entities = self._entities
        run = self.client.create_run(self.experiment_id, run_name=record["run_id"], tags=record_tags(record))
        run_id = run.info.run_id
        try:
            params = [entities.Param(key, value) for key, value in record_params(record).items()]
            for start in range(0, len(params), PARAMS_PER_BATCH):
                self.client.log_batch(run_id, params=params[start : start + PARAMS_PER_BATCH])
            metrics = [entities.Metric(key, value, 0, 0) for key, value in record_metrics(record).items()]
            metrics += [entities.Metric(CURVE_METRIC, mean, 0, step) for step, mean in record_curve(record)]
            self.client.log_batch(run_id, metrics=metrics)
            self.client.log_artifact(run_id, str(path))
        except BaseException:
            self.client.set_terminated(run_id, status="FAILED")  # not FINISHED: a rerun logs the record again
            raise
        self.client.set_terminated(run_id)
        self._logged.add(record["checksum"])
        return True


class WandbTracker:
    """One W&B run per record, in one project; the checksums logged go to ``<out>/tracking/wandb-<project>.txt``.

    :param project: The W&B project
    :param out_dir: The grid's output folder
    """

    def __init__(self, project: str, out_dir: Path) -> None:
        try:
            wandb = importlib.import_module("wandb")
        except ModuleNotFoundError as error:  # no extra installs it: W&B is the user's choice, as in rl-zoo3
            raise MissingExtraError("--track wandb needs wandb: pip install wandb", name=error.name) from error
        self.wandb = wandb
        self.project = project
        self.marker = out_dir / "tracking" / f"wandb-{_key(project).replace('/', '_')}.txt"
        self.description = f"W&B project {project!r}"
        self._logged = set(self.marker.read_text().split()) if self.marker.is_file() else set()

    def log(self, record: Mapping[str, Any], path: Path) -> bool:
        if record["checksum"] in self._logged:
            return False
        tags = record_tags(record)
        with self.wandb.init(
            project=self.project,
            name=record["run_id"],
            config={**record_params(record), **tags},
            tags=[tags["env_id"], tags["variant"], tags["algo"]],
            job_type="compare-run",
        ) as run:
            run.define_metric(CURVE_METRIC, step_metric="timestep")
            for step, mean in record_curve(record):
                run.log({"timestep": step, CURVE_METRIC: mean})
            run.summary.update(record_metrics(record))
            artifact = self.wandb.Artifact(re.sub(r"[^\w\-.]", "_", record["run_id"]), type="compare-record")
            artifact.add_file(str(path))
            run.log_artifact(artifact)
        self.marker.parent.mkdir(parents=True, exist_ok=True)
        with self.marker.open("a") as file:
            file.write(record["checksum"] + "\n")
        self._logged.add(record["checksum"])
        return True


def open_tracker(track: str, experiment: str, out_dir: Path) -> Tracker:
    """The tracker that ``--track`` names, its package imported and its experiment (MLflow) opened.

    :param track: ``--track``'s value (see :func:`parse_track`)
    :param experiment: MLflow's experiment, or W&B's project when ``track`` names none
    :param out_dir: The grid's output folder
    :raises MissingExtraError: if mlflow or wandb is not installed (one line with its pip command)
    :raises ValueError: if ``track`` is not one of :data:`TRACKERS`
    """
    kind, where = parse_track(track)
    if kind == "mlflow":
        return MlflowTracker(experiment, where)
    return WandbTracker(where or experiment, out_dir)


def track_records(tracker: Tracker, records: Iterable[tuple[Mapping[str, Any], Path]]) -> tuple[int, int]:
    """Log each (record, its file) not logged before; returns how many were logged and how many were there."""
    logged = again = 0
    for record, path in records:
        if tracker.log(record, path):
            logged += 1
        else:
            again += 1
    return logged, again
