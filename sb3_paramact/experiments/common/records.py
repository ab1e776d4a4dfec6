"""Run records: one JSON file per finished run, checksummed, written atomically, with the files it vouches for.

A record is finished exactly when its file exists and verifies: it parses, carries the current
:data:`SCHEMA`, its checksum matches its content, it has the fields its kind requires, and every file it
lists exists with the recorded SHA-256. Anything else is damaged: :meth:`RunStore.verify` says why, and
:meth:`RunStore.quarantine` moves it aside (``<name>.damaged``) so that the run is done again.

A record may also list *artifacts* (e.g. a trained model): files it vouches for when present but does
not need, so that a checkout which leaves large ones out of git still holds the finished run. An
artifact that is present must match its SHA-256; :meth:`RunStore.artifact` finds one and says clearly
when it is absent.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: Version of the record layout; a record of another version counts as damaged (and its run is redone).
SCHEMA = 1
#: Fields every record has, whatever its kind.
COMMON_FIELDS: tuple[str, ...] = ("schema", "kind", "run_id", "config", "versions", "machine", "files", "checksum")


def _umask() -> int:
    # os.umask can only be read by setting it; set it straight back.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


class WriteFailed(OSError):
    """A file could not be written (a full disk, a read-only folder): ``filename`` names it, ``strerror`` says why."""


def atomic_write_bytes(path: Path, content: bytes) -> None:
    """Write ``content`` to ``path`` through a temporary file and a rename, so readers never see half a file.

    The file gets the permissions a plain ``open(path, "w")`` would give (``0o666`` less the umask), not
    the ``0o600`` of the temporary file. On failure the temporary file is removed and ``path`` is as it was.

    :raises WriteFailed: naming ``path``, for any OS error on the way
    """
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as handle:
            handle.write(content)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException as error:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(error, OSError) and not isinstance(error, WriteFailed):
            raise WriteFailed(error.errno, error.strerror or str(error), str(path)) from error
        raise


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def sha256(content: bytes) -> str:
    """The hex SHA-256 of ``content``."""
    return hashlib.sha256(content).hexdigest()


def _canonical(record: dict[str, Any]) -> bytes:
    body = {key: value for key, value in record.items() if key != "checksum"}
    return json.dumps(body, sort_keys=True, separators=(",", ":"), default=jsonable).encode("utf-8")


def jsonable(value: Any) -> Any:
    """JSON fallback for numpy scalars and arrays, paths and classes."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, type):
        return f"{value.__module__}.{value.__qualname__}"
    return repr(value)


def make_record(
    kind: str,
    run_id: str,
    config: dict[str, Any],
    result: dict[str, Any],
    files: dict[str, bytes],
    versions: dict[str, str],
    machine: dict[str, Any],
    artifacts: dict[str, bytes] | None = None,
) -> dict[str, Any]:
    """A finished run's record: its result fields beside the common ones, and the checksums of its files.

    :param kind: What ran (e.g. ``"compare-run"``, ``"adapt-cell"``); decides the required result fields
    :param run_id: The run's id (the record's file name)
    :param config: The run's full configuration
    :param result: What the run measured (top-level fields of the record)
    :param files: Relative path (to the output folder) -> content of each file the run produced
    :param versions: Library versions (:func:`~sb3_paramact.experiments.common.machine.library_versions`)
    :param machine: The machine (:func:`~sb3_paramact.experiments.common.machine.machine_info`)
    :param artifacts: Relative path -> content of each file the record vouches for but does not need
    """
    clash = sorted(set(result) & set(COMMON_FIELDS))
    if clash:
        raise ValueError(f"result fields {clash} clash with the record's own fields")
    record: dict[str, Any] = {
        **result,
        "schema": SCHEMA,
        "kind": kind,
        "run_id": run_id,
        "config": config,
        "versions": versions,
        "machine": machine,
        "files": {relative: sha256(content) for relative, content in sorted(files.items())},
    }
    if artifacts:
        overlap = sorted(set(artifacts) & set(files))
        if overlap:
            raise ValueError(f"{overlap} are listed both as files and as artifacts")
        record["artifacts"] = {relative: sha256(content) for relative, content in sorted(artifacts.items())}
    # Round-trip through JSON so that the checksum is of what a reader will see.
    record = json.loads(json.dumps(record, default=jsonable))
    record["checksum"] = sha256(_canonical(record))
    return record


@dataclass(frozen=True)
class Damage:
    """A record that does not verify: its file and why."""

    path: Path
    reason: str

    def __str__(self) -> str:
        return f"{self.path}: {self.reason}"


class RunStore:
    """Finished runs: records in ``<root>/records/<run_id>.json``, their files anywhere under ``root``.

    :param root: The output folder
    :param required: Kind -> result fields a record of that kind must have
    """

    def __init__(self, root: Path | str, required: dict[str, tuple[str, ...]] | None = None) -> None:
        self.root = Path(root)
        self.records_dir = self.root / "records"
        self.required = required or {}

    def path(self, run_id: str) -> Path:
        """The record file of ``run_id``."""
        if not run_id or "/" in run_id or run_id.startswith("."):
            raise ValueError(f"run_id must be a non-empty file name without '/', got {run_id!r}")
        return self.records_dir / f"{run_id}.json"

    def verify(self, run_id: str) -> Damage | None:
        """None if ``run_id`` has a record that verifies (see the module's docstring), else what is wrong.

        A run without any record file is not damaged: it is not finished; use :meth:`is_done`.
        """
        path = self.path(run_id)
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return Damage(path, "no record")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
            return Damage(path, f"unreadable ({type(error).__name__}: {error})")
        return self._check(path, record)

    def _check(self, path: Path, record: Any) -> Damage | None:
        if not isinstance(record, dict):
            return Damage(path, f"not a JSON object but {type(record).__name__}")
        missing = [key for key in COMMON_FIELDS if key not in record]
        if missing:
            return Damage(path, f"missing fields {missing}")
        if record["schema"] != SCHEMA:
            return Damage(path, f"schema {record['schema']!r}, expected {SCHEMA}")
        if record["checksum"] != sha256(_canonical(record)):
            return Damage(path, "checksum mismatch (edited or partly written)")
        if record["run_id"] != path.stem:
            return Damage(path, f"holds run {record['run_id']!r}")
        missing = [key for key in self.required.get(record["kind"], ()) if key not in record]
        if missing:
            return Damage(path, f"missing fields {missing} of kind {record['kind']!r}")
        for relative, digest in record["files"].items():
            file = self.root / relative
            if not file.is_file():
                return Damage(path, f"its file {file} is missing")
            if sha256(file.read_bytes()) != digest:
                return Damage(path, f"its file {file} does not match its checksum")
        artifacts = record.get("artifacts", {})
        if not isinstance(artifacts, dict):
            return Damage(path, f"its artifacts are not a mapping but {type(artifacts).__name__}")
        for relative, digest in artifacts.items():
            file = self.root / relative
            if file.is_file() and sha256(file.read_bytes()) != digest:
                return Damage(path, f"its artifact {file} does not match its checksum")
        return None

    def is_done(self, run_id: str) -> bool:
        """Whether ``run_id`` has a record that verifies."""
        return self.verify(run_id) is None

    def quarantine(self, damage: Damage) -> Path:
        """Move a damaged record aside to ``<name>.damaged`` (kept for inspection); return the new path."""
        target = damage.path.with_name(damage.path.name + ".damaged")
        os.replace(damage.path, target)
        return target

    def save(self, record: dict[str, Any], files: dict[str, bytes]) -> None:
        """Write ``files`` (relative to the root), then the record, which marks the run finished."""
        for relative, content in files.items():
            atomic_write_bytes(self.root / relative, content)
        text = json.dumps(record, indent=1, sort_keys=True, default=jsonable)
        atomic_write_text(self.path(record["run_id"]), text)

    def load(self, run_id: str) -> dict[str, Any]:
        """The record of ``run_id`` (verified).

        :raises ValueError: naming the file, if the record is missing or damaged
        """
        damage = self.verify(run_id)
        if damage is not None:
            raise ValueError(f"run record {damage}")
        data: dict[str, Any] = json.loads(self.path(run_id).read_text(encoding="utf-8"))
        return data

    def artifact(self, record: dict[str, Any], suffix: str) -> Path | None:
        """The file of ``record`` (required or artifact) whose path ends with ``suffix``; None if it lists none.

        :raises FileNotFoundError: naming the file and the run, if the record lists it but it is absent
        """
        listed = [*record["files"], *record.get("artifacts", {})]
        matches = [relative for relative in listed if relative.endswith(suffix)]
        if not matches:
            return None
        file = self.root / matches[0]
        if not file.is_file():
            raise FileNotFoundError(
                f"{file} (of finished run {record['run_id']}) is not in this checkout: large artifacts are kept "
                f"out of git; remove {self.path(record['run_id'])} and rerun the grid to make it again"
            )
        return file

    def run_ids(self) -> list[str]:
        """The ids of every record file (verified or not), sorted."""
        return sorted(path.stem for path in self.records_dir.glob("*.json"))

    def records(self) -> list[dict[str, Any]]:
        """Every record that verifies, ordered by run id."""
        return [self.load(run_id) for run_id in self.run_ids() if self.is_done(run_id)]


#: The kind of a compare record, and the result fields it must have to be reused.
COMPARE_RECORD_KIND = "compare-run"
COMPARE_RECORD_FIELDS: tuple[str, ...] = (
    "policy_class",
    "curve",
    "best_timestep",
    "best_eval_mean",
    "test_mean_reward",
    "episodes",
    "train_seconds",
)


def open_compare_store(out_dir: Path) -> RunStore:
    """The finished runs of a ``compare`` output folder (``adapt --models-from`` reads them too)."""
    return RunStore(out_dir, {COMPARE_RECORD_KIND: COMPARE_RECORD_FIELDS})
