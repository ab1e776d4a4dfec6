"""Trust at every door: what ``compare`` and ``adapt`` read from a folder is checked before it is believed.

Records name files inside their folder only, their numbers agree with each other and with their traces, a
FIFO is refused instead of read, a report never silently shrinks, each command keeps to its own folders, a
full disk leaves no lock behind, and ``adapt``'s records name their models the same on every machine.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from sb3_paramact.common.atomic import WriteFailed, atomic_write_text
from sb3_paramact.experiments.adapt.cells import CELL
from sb3_paramact.experiments.adapt.cells import open_store as open_adapt_store
from sb3_paramact.experiments.common import locks
from sb3_paramact.experiments.common.records import (
    RunStore,
    _canonical,
    make_record,
    open_compare_store,
    sha256,
)
from sb3_paramact.experiments.compare.command import main as compare

GRID = [
    "--seeds", "2",
    "--n-timesteps", "200",
    "--trials", "1",
    "--episodes", "2",
    "--max-steps", "40",
    "--eval-freq", "100",
    "--eval-episodes", "1",
    "--set", "learning_starts=100",
    "--set", "policy_kwargs={net_arch: [8]}",
    "--bootstrap-reps", "50",
]  # fmt: skip
ADAPT = ["--preset", "quick", "--gain", "0.5", "--adapt-steps", "100", "--eval-every", "100", "--eval-episodes", "1",
         "--max-steps", "40"]  # fmt: skip
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def grid(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished tiny ``compare`` grid with its report: DDPG on Pendulum, seeds 0 and 1 of param and classic."""
    out = tmp_path_factory.mktemp("grid") / "grid"
    assert compare([*GRID, "--workers", "1", "--out", str(out)]) == 0
    return out


@pytest.fixture
def folder(grid: Path, tmp_path: Path) -> Path:
    """A copy of :func:`grid` that a test may change."""
    return Path(shutil.copytree(grid, tmp_path / "grid", symlinks=True))


def _rewrite(path: Path, change: Any) -> None:
    """Change a record with ``change`` and recompute its checksum, as a forger would."""
    record = json.loads(path.read_text())
    change(record)
    record["checksum"] = sha256(_canonical(record))
    atomic_write_text(path, json.dumps(record, indent=1, sort_keys=True))


def _report_files(out: Path) -> dict[str, bytes]:
    names = ["report.md", "summary.json", "episodes.csv", "runs.jsonl"]
    return {name: (out / name).read_bytes() for name in names} | {
        f"figures/{p.name}": p.read_bytes() for p in sorted((out / "figures").glob("*.png"))
    }


# 1. A record's files stay inside its folder.


@pytest.mark.parametrize("where", ["up", "absolute", "symlink"])
def test_a_record_naming_a_file_outside_its_folder_is_damaged(tmp_path: Path, where: str) -> None:
    root, outside = tmp_path / "out", tmp_path / "elsewhere"
    outside.mkdir()
    (outside / "hostname").write_bytes(b"a machine's secret")
    (root / "records").mkdir(parents=True)
    (root / "link").symlink_to(outside)
    relative = {"up": "../elsewhere/hostname", "absolute": str(outside / "hostname"), "symlink": "link/hostname"}
    record = make_record(
        "demo", "r1", {}, {"score": 1.0}, {relative[where]: b"a machine's secret"}, {}, {}
    )  # the right checksum of the file outside
    atomic_write_text(root / "records" / "r1.json", json.dumps(record))
    store = RunStore(root, {"demo": ("score",)})
    damage = store.verify("r1")
    assert damage is not None and "refused, nothing outside" in damage.reason, damage
    with pytest.raises(ValueError, match=r"out of the folder|absolute path"):
        store.artifact(record, "hostname")
    with pytest.raises(ValueError, match=r"out of the folder|absolute path"):
        store.save(record, {relative[where]: b"overwritten"})
    assert (outside / "hostname").read_bytes() == b"a machine's secret"


# 2. Rewritten numbers with a recomputed checksum are cross-checked.


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        (lambda r: r.update(test_mean_reward=r["test_mean_reward"] + 50), "test_mean_reward"),
        (lambda r: r["episodes"][1].update(step_reward=0.0), "step_reward"),
        (lambda r: r.update(best_eval_mean=r["best_eval_mean"] + 50), "best_eval_mean"),
        # Every number made to agree but the trace: test episode 0 is traced step by step in trace.npz.
        (
            lambda r: [
                r["episodes"][0].update(reward=r["episodes"][0]["reward"] + 50),
                r["episodes"][0].update(step_reward=r["episodes"][0]["reward"] / r["episodes"][0]["length"]),
                r.update(test_mean_reward=sum(e["reward"] for e in r["episodes"]) / len(r["episodes"])),
            ],
            "is not its trace",
        ),
    ],
)
def test_rewritten_rewards_with_a_recomputed_checksum_are_named(
    folder: Path, capsys: pytest.CaptureFixture[str], change: Any, reason: str
) -> None:
    store = open_compare_store(folder)
    run_id = next(r for r in store.run_ids() if "__param__seed0__" in r)
    _rewrite(store.path(run_id), change)
    damage = store.verify(run_id)
    assert damage is not None and damage.reason.startswith("inconsistent: ") and reason in damage.reason, damage
    assert compare([*GRID, "--out", str(folder), "--report-only"]) == 0
    assert f"not in the report: {store.path(run_id)}: inconsistent" in capsys.readouterr().err
    assert run_id not in (folder / "runs.jsonl").read_text()


def test_an_adapt_cell_whose_mean_is_not_that_of_its_episodes_is_damaged(tmp_path: Path) -> None:
    store = open_adapt_store(tmp_path)
    before = {"mean": 2.0, "std": 1.0, "episodes": [1.0, 3.0]}
    result = {"variant": "param", "seed": 0, "arm": "baseline", "before": before, "after": dict(before)}
    store.save(make_record(CELL, "param__seed0__baseline", {}, result, {}, {}, {}), {})
    assert store.is_done("param__seed0__baseline")
    _rewrite(store.path("param__seed0__baseline"), lambda r: r["after"].update(mean=9.0))
    damage = store.verify("param__seed0__baseline")
    assert damage is not None and "after mean 9.0" in damage.reason


def test_the_docs_say_the_checksum_detects_damage_not_forgery() -> None:
    text = (Path(__file__).parent.parent / "docs" / "compare.md").read_text()
    assert "detects damage, not forgery" in text


# 3. What is not a regular file is refused, not read.


def test_a_fifo_in_place_of_a_record_is_refused_without_blocking(folder: Path) -> None:
    store = open_compare_store(folder)
    run_id = store.run_ids()[0]
    store.path(run_id).unlink()
    os.mkfifo(store.path(run_id))
    command = [sys.executable, "-m", "sb3_paramact", "compare", *GRID, "--out", str(folder), "--report-only"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120, env=ENV)  # no hang
    assert result.returncode == 0, result.stderr
    assert f"{store.path(run_id)}: not a regular file but a FIFO" in result.stderr
    damage = store.verify(run_id)
    assert damage is not None and damage.reason == "not a regular file but a FIFO"


def test_a_fifo_as_conf_file_is_refused_in_one_line(tmp_path: Path) -> None:
    fifo = tmp_path / "tuned.yml"
    os.mkfifo(fifo)
    command = [sys.executable, "-m", "sb3_paramact", "compare", *GRID, "--conf-file", str(fifo)]
    result = subprocess.run([*command, "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert f"error: --conf-file {str(fifo)!r} is a FIFO, not a regular file" in result.stderr.splitlines()[-1]
    assert not (tmp_path / "out").exists()


# 4. A report never shrinks without saying so.


def test_a_report_of_fewer_runs_is_refused_unless_allowed(folder: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert compare([*GRID, "--out", str(folder), "--report-only"]) == 0  # the report names this copy's --out
    made = _report_files(folder)
    fewer = [*GRID, "--seeds", "1", "--out", str(folder), "--report-only"]
    with pytest.raises(SystemExit) as info:
        compare(fewer)
    assert info.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert "runs.jsonl holds 4 runs; this report would leave out 2 of them" in error and "--allow-fewer" in error
    assert _report_files(folder) == made  # nothing rewritten
    assert compare([*fewer, "--allow-fewer"]) == 0
    err = capsys.readouterr().err
    assert "--allow-fewer: " in err and "writing the smaller report" in err
    assert "the report leaves out 2 finished runs of" in err and "--seeds" in err
    assert len((folder / "runs.jsonl").read_text().splitlines()) == 2
    # Asked for again, the folder's runs come back: a report of more runs is never refused.
    assert compare([*GRID, "--out", str(folder), "--report-only"]) == 0
    assert _report_files(folder) == made


def test_a_training_invocation_of_fewer_runs_is_refused_before_training(
    folder: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    records = sorted(p.name for p in (folder / "records").iterdir())
    with pytest.raises(SystemExit) as info:
        compare([*GRID, "--seeds", "5,", "--workers", "1", "--out", str(folder)])
    assert info.value.code == 2 and "would leave out 4 of them" in capsys.readouterr().err
    assert sorted(p.name for p in (folder / "records").iterdir()) == records  # seed 5 was not trained


# 5. Each command keeps to its own folders.


def test_adapt_refuses_a_compare_folder_as_out(grid: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sb3_paramact.experiments.adapt.command import main as adapt

    records = sorted(p.name for p in (grid / "records").iterdir())
    with pytest.raises(SystemExit) as info:
        adapt([*ADAPT, "--out", str(grid)])
    assert info.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"--out {str(grid)!r} was made by sb3-paramact compare" in error and "not by adapt" in error
    assert sorted(p.name for p in (grid / "records").iterdir()) == records and not (grid / "config.json").exists()


def test_compare_refuses_an_adapt_folder_as_out_or_report_dir(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = open_adapt_store(tmp_path / "adapted")
    result = {"variant": "param", "seed": 0, "arm": "head_only", "curve": []}
    store.save(make_record(CELL, "param__seed0__head_only", {}, result, {}, {}, {}), {})
    for option in ("--out", "--report-dir"):
        with pytest.raises(SystemExit) as info:
            compare([*GRID, "--out", str(tmp_path / "new"), option, str(tmp_path / "adapted")])
        assert info.value.code == 2
        error = capsys.readouterr().err.strip().splitlines()[-1]
        assert f"{option} {str(tmp_path / 'adapted')!r} was made by sb3-paramact adapt" in error
    assert sorted(p.name for p in (tmp_path / "adapted" / "records").iterdir()) == ["param__seed0__head_only.json"]


# 6. Nothing verifies: the report says so and keeps no figure of the runs it held.


def test_report_only_with_no_run_verifying_leaves_no_stale_figure(
    folder: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert len(list((folder / "figures").glob("*.png"))) == 6  # 4, and the Pendulum claim's looks and seeds
    for path in (folder / "records").glob("*.json"):
        path.write_text(path.read_text()[:50])
    assert compare([*GRID, "--out", str(folder), "--report-only"]) == 0
    assert "none of the 4 runs' records verifies: the report holds no run" in capsys.readouterr().err
    assert "finished runs: 0 of 4; missing or failed: " in (folder / "report.md").read_text()
    assert (folder / "runs.jsonl").read_text() == "" and list((folder / "figures").iterdir()) == []


def test_a_report_of_fewer_variants_removes_the_figures_it_no_longer_draws(folder: Path) -> None:
    assert (folder / "figures" / "Pendulum-v1_activation.png").is_file()
    argv = [*GRID, "--variants", "classic", "--out", str(folder), "--report-only", "--allow-fewer"]
    assert compare(argv) == 0
    assert sorted(p.name for p in (folder / "figures").iterdir()) == [
        f"Pendulum-v1_{name}.png" for name in ("actions", "rewards", "training")
    ]


# 7. A full disk: one line naming the folder, no lock file left.


def _full_disk(*args: Any, **kwargs: Any) -> Any:
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.parametrize("call", ["pwrite", "ftruncate", "open"])
def test_a_lock_on_a_full_disk_names_its_folder_and_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, call: str
) -> None:
    monkeypatch.setattr(locks.os, call, _full_disk)
    with pytest.raises(WriteFailed) as info:
        locks.try_lock(tmp_path / ".report.lock", "a note")
    assert info.value.filename == str(tmp_path) and "No space left on device" in str(info.value.strerror)
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []


def test_compare_on_a_full_report_dir_says_so_in_one_line(
    folder: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(locks.os, "pwrite", _full_disk)
    assert compare([*GRID, "--out", str(folder), "--report-only"]) == 1
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith(f"[compare] cannot write {folder}: No space left on device (taking the lock .report.lock)")
    assert not (folder / ".report.lock").exists()


# 8. The summary of --until-decided counts the runs every round trained.


def test_until_decided_counts_the_runs_trained_in_every_round(
    folder: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from sb3_paramact.experiments.compare import claims

    claim = claims.Claim(
        "Pendulum-v1", "param", "classic", "seed_scores", 1, 1e-6, "test", first=2, round=1, max_seeds=3
    )
    monkeypatch.setattr(claims, "CLAIMS", (claim,))
    assert compare([*GRID, "--workers", "1", "--out", str(folder), "--until-decided"]) == 0
    summary = capsys.readouterr().err.strip().splitlines()[-1]
    assert "2 runs finished, 4 reused, 0 failed; 1 rounds of seeds" in summary, summary


# 9. adapt names --models-from's models relative to it, with their checksums.


def _grid_models(config: dict[str, Any]) -> dict[str, dict[str, Any]]:
    models: dict[str, dict[str, Any]] = config["grid_models"]
    return models


def test_adapt_records_name_grid_models_the_same_on_every_machine(grid: Path, tmp_path: Path) -> None:
    from sb3_paramact.experiments.adapt.command import main as adapt

    out = tmp_path / "adapted"
    argv = [*ADAPT, "--seeds", "0,", "--out", str(out)]
    assert adapt([*argv, "--models-from", str(grid)]) == 0
    config = json.loads((out / "config.json").read_text())
    store = open_compare_store(grid)
    for variant in ("param", "classic"):
        entry = _grid_models(config)[variant]["0"]
        assert entry["file"].startswith("runs/") and entry["file"].endswith("/best_model.zip")
        assert entry["sha256"] == sha256((grid / entry["file"]).read_bytes())
        for arm in ("baseline", "head_only", "full"):
            record = open_adapt_store(out).load(f"{variant}__seed0__{arm}")
            assert record["model_file"] == entry["file"]
            assert record["config"]["grid_models"] == config["grid_models"]
    assert str(tmp_path) not in (out / "config.json").read_text() and store.run_ids()
    # Another machine's clone of both folders: the same records, the same config.json, no cell redone.
    clone = tmp_path / "clone"
    shutil.copytree(grid, clone / "grid")
    shutil.copytree(out, clone / "adapted")
    records = {p.name: p.read_bytes() for p in (out / "records").glob("*.json")}
    argv = [*ADAPT, "--seeds", "0,", "--out", str(clone / "adapted")]
    assert adapt([*argv, "--models-from", str(clone / "grid")]) == 0
    assert {p.name: p.read_bytes() for p in (clone / "adapted" / "records").glob("*.json")} == records
    assert (clone / "adapted" / "config.json").read_bytes() == (out / "config.json").read_bytes()


def test_an_adapt_folder_of_the_older_layout_is_read_and_said_to_be_so(
    grid: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from sb3_paramact.experiments.adapt.command import main as adapt

    out = tmp_path / "adapted"
    argv = [*ADAPT, "--seeds", "0,", "--out", str(out), "--models-from", str(grid)]
    assert adapt(argv) == 0
    summary = (out / "summary.md").read_bytes()
    records = {p.name: p.read_bytes() for p in (out / "records").glob("*.json")}
    config = json.loads((out / "config.json").read_text())
    assert all(sorted(seeds) == ["0"] for seeds in _grid_models(config).values())  # only the models adapted
    # The older layout: the absolute path on the machine that made the folder of every model the grid held.
    for variant, seeds in _grid_models(config).items():
        for run in sorted(grid.glob(f"runs/*__{variant}__seed*/best_model.zip")):
            seeds[run.parent.name.split("__seed")[1].split("__")[0]] = f"/elsewhere/{run.relative_to(grid)}"
    (out / "config.json").write_text(json.dumps(config, indent=1, sort_keys=True) + "\n")
    capsys.readouterr()
    assert adapt(argv) == 0
    err = capsys.readouterr().err
    assert f"{out / 'config.json'} is of the older layout" in err
    assert {p.name: p.read_bytes() for p in (out / "records").glob("*.json")} == records  # no cell redone
    assert (out / "summary.md").read_bytes() == summary
    assert "/elsewhere/" not in (out / "config.json").read_text()
