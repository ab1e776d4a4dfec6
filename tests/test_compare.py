"""``sb3-paramact compare`` end to end on a tiny grid, its resumption, its faults and its bad input."""

from __future__ import annotations

import csv
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from stable_baselines3 import DDPG
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from sb3_paramact.experiments.common.backends import GridResult, run_tasks
from sb3_paramact.experiments.common.records import open_compare_store as open_store
from sb3_paramact.experiments.compare.command import build_parser, grid_from_args, main
from sb3_paramact.experiments.compare.engines import engine_table
from sb3_paramact.experiments.compare.spec import RunSpec
from sb3_paramact.experiments.compare.worker import CompareTask, execute_task


def run_grid(specs: list[RunSpec], out: Path, **kwargs: object) -> GridResult:
    return run_tasks([CompareTask(s) for s in specs], execute_task, open_store(out), label="compare", **kwargs)  # type: ignore[arg-type]


TINY = [
    "--seeds", "2",
    "--n-timesteps", "300",
    "--trials", "2",
    "--episodes", "1",
    "--max-steps", "60",
    "--eval-freq", "150",
    "--eval-episodes", "2",
    "--set", "learning_starts=100",
    "--set", "policy_kwargs={net_arch: [8]}",
    "--set", "callback=[{sb3_paramact.callbacks.ParamActivationCallback: "
    "{log_freq: 100, figure_freq: 150, actuator_names: [torque]}}]",
    "--bootstrap-reps", "200",
]  # fmt: skip


def _records(out: Path) -> list[Path]:
    return sorted((out / "records").glob("*.json")) if (out / "records").is_dir() else []


def test_tiny_grid_end_to_end_with_interruption(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    command = [
        sys.executable,
        "-m",
        "sb3_paramact.experiments.compare",
        *TINY,
        "--workers",
        "1",
        "--out",
        str(out),
    ]
    # Interrupt the first invocation as soon as one run has finished.
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 240
    while not _records(out) and time.time() < deadline and process.poll() is None:
        time.sleep(0.2)
    process.send_signal(signal.SIGKILL)
    process.wait()
    first = {p.name: p.stat().st_mtime_ns for p in _records(out)}
    assert 1 <= len(first) < 4
    assert not list(out.rglob("*.tmp")), "a kill left a temporary file visible as a result"

    stderr = io.StringIO()
    code = subprocess.run(command, capture_output=True, text=True)
    stderr.write(code.stderr)
    assert code.returncode == 0, code.stderr
    assert f"{4 - len(first)} runs to do, {len(first)} already finished" in code.stderr
    records = _records(out)
    assert len(records) == 4
    assert {p.name: p.stat().st_mtime_ns for p in records if p.name in first} == first  # never redone

    for name in ("report.md", "summary.json", "runs.jsonl", "episodes.csv"):
        assert (out / name).is_file(), name
    for figure in ("training", "rewards", "actions", "activation"):
        assert (out / "figures" / f"Pendulum-v1_{figure}.png").stat().st_size > 1000, figure

    # Records: one per run (with settings and versions), one per test episode.
    runs = [json.loads(line) for line in (out / "runs.jsonl").read_text().splitlines()]
    assert len(runs) == 4
    assert all(run["versions"]["stable-baselines3"] and run["config"]["settings"]["policy"] for run in runs)
    assert all(run["command"].startswith("sb3-paramact compare --seeds 2") for run in runs)
    assert {run["policy_class"] for run in runs} == {"ParamTanhPolicy", "ClassicTanhPolicy"}
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert len(rows) == 4 * 2

    # The report's numbers agree with the per-episode records.
    summary = json.loads((out / "summary.json").read_text())["Pendulum-v1"]
    report = (out / "report.md").read_text()
    means = {}
    for variant in ("param", "classic"):
        rewards = np.array([float(r["reward"]) for r in rows if r["variant"] == variant])
        steps = np.array([float(r["step_reward"]) for r in rows if r["variant"] == variant])
        lengths = np.array([int(r["length"]) for r in rows if r["variant"] == variant])
        np.testing.assert_allclose(steps, rewards / lengths)
        assert np.all(lengths <= 60)
        stats = summary["variants"][variant]
        assert stats["episode_reward"]["mean"] == pytest.approx(rewards.mean())
        assert stats["episode_reward"]["std"] == pytest.approx(rewards.std())
        assert stats["step_reward"]["mean"] == pytest.approx(steps.mean())
        assert f"{rewards.mean():.2f} ± {rewards.std():.2f}" in report
        assert stats["budget"] == "300 steps, net_arch [8]"
        seed_scores = [
            np.mean([float(r["reward"]) for r in rows if r["variant"] == variant and int(r["seed"]) == s])
            for s in (0, 1)
        ]
        assert stats["seed_scores"] == pytest.approx(seed_scores)
        means[variant] = rewards.mean()
    assert "| training budget | 300 steps, net_arch [8] | 300 steps, net_arch [8] |" in report
    improvement = 100 * (means["param"] - means["classic"]) / abs(means["classic"])
    assert summary["comparison"]["episode_improvement"] == pytest.approx(improvement)
    assert f"{improvement:.2f} %" in report
    # Both variants are tested on the same episodes.
    seeds = {v: sorted(int(r["test_seed"]) for r in rows if r["variant"] == v) for v in ("param", "classic")}
    assert seeds["param"] == seeds["classic"]

    # TensorBoard logs for every run, with the callback's and the checkpoint evaluation's tags.
    event_dirs = sorted({p.parent for p in (out / "tb").rglob("events.out.tfevents.*")})
    assert len(event_dirs) == 4
    accumulator = EventAccumulator(str(next(d for d in event_dirs if "__param__" in d.name)))
    accumulator.Reload()
    assert {"eval/mean_reward", "paramact/smoothness/caps_sm", "paramact/k_mean/torque"} <= set(
        accumulator.Tags()["scalars"]
    )

    # A third invocation redoes nothing.
    again = subprocess.run(command, capture_output=True, text=True)
    assert again.returncode == 0 and "0 runs to do, 4 already finished" in again.stderr


def test_failing_run_does_not_stop_the_others(tmp_path: Path) -> None:
    args = build_parser().parse_args([*TINY, "--seeds", "1", "--variants", "param"])
    _, (good,) = grid_from_args(args)
    bad = RunSpec.from_dict({**good.to_dict(), "settings": {**good.settings, "env_kwargs": {"no_such_option": 1}}})
    result = run_grid([bad, good], tmp_path, workers=1, stream=io.StringIO())
    assert result.finished == [good.run_id]
    assert set(result.failed) == {bad.run_id} and "no_such_option" in result.failed[bad.run_id]
    assert "no_such_option" in (tmp_path / "errors" / f"{bad.run_id}.txt").read_text()
    assert open_store(tmp_path).is_done(good.run_id)
    assert not open_store(tmp_path).is_done(bad.run_id)


def test_changed_settings_make_new_runs() -> None:
    base = grid_from_args(build_parser().parse_args(TINY))[1]
    changed = grid_from_args(build_parser().parse_args([*TINY, "--set", "tau=0.01"]))[1]
    assert len(base) == len(changed) == 4
    assert not {s.run_id for s in base} & {s.run_id for s in changed}
    assert [s.run_id for s in base] == [s.run_id for s in grid_from_args(build_parser().parse_args(TINY))[1]]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--envs", "NoSuchEnv-v0"], "choose from ['Pendulum-v1', 'LunarLanderContinuous-v3', 'BipedalWalker-v3']"),
        (["--preset", "huge"], "invalid choice: 'huge'"),
        (["--algo", "a2c"], "invalid choice: 'a2c'"),
        (["--seeds", "0"], "--seeds 0 asks for no seed"),
        (["--trials", "-3"], "--trials must be a positive integer"),
        (["--workers", "zero"], "--workers must be a positive integer"),
        (["--set", "gama=0.9"], "gama"),
        (["--set", "nonsense"], "KEY=VALUE"),
        (["--set", "learning_rate=[1"], "--set learning_rate: '[1' is not valid YAML"),
        (["--set", "policy_kwargs={k_range: [25, 0.1]}"], "k_range"),
        (["--set", "policy_kwargs={squash: relu}"], "squash must be one of ('tanh', 'sigmoid')"),
        (["--set", "policy_kwargs={activation_fn: nn.NoSuch}"], "activation_fn='nn.NoSuch' names no class"),
        (["--n-timesteps", "200", "--set", "learning_starts=100000"], "nothing would be trained"),
        (["--set", "callback=no.such.Callback"], "callback"),
        (["--envs", "Pendulum-v1", "--set", "env_kwargs={no_such: 1}"], "cannot be made"),
    ],
)
def test_bad_input_fails_before_training(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([*argv, "--out", str(tmp_path / "never")])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


def test_out_that_is_a_file_is_refused_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("x")
    with pytest.raises(SystemExit):
        main([*TINY, "--out", str(tmp_path / "file")])
    assert "exists and is not a folder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([*TINY, "--out", str(tmp_path / "file" / "below")])
    assert "cannot be created" in capsys.readouterr().err


def test_zoo_style_class_names_in_policy_kwargs_are_accepted() -> None:
    import torch.nn as nn

    args = build_parser().parse_args([*TINY, "--set", "policy_kwargs={net_arch: [8], activation_fn: nn.Tanh}"])
    _, specs = grid_from_args(args)
    assert specs[0].settings["policy_kwargs"]["activation_fn"] is nn.Tanh


def test_a_damaged_record_is_named_and_its_run_redone(tmp_path: Path) -> None:
    args = build_parser().parse_args([*TINY, "--seeds", "1", "--variants", "classic"])
    _, specs = grid_from_args(args)
    first = run_grid(specs, tmp_path, workers=1, stream=io.StringIO())
    store = open_store(tmp_path)
    (run_id,) = first.finished
    reward = store.load(run_id)["test_mean_reward"]
    path = store.path(run_id)
    path.write_text(path.read_text()[:100])  # a truncated record
    log = io.StringIO()
    second = run_grid(specs, tmp_path, workers=1, stream=log)
    assert second.damaged == [run_id] and second.finished == [run_id]
    assert f"damaged record {path}" in log.getvalue()
    assert store.load(run_id)["test_mean_reward"] == reward  # same seed, same machine: the same result
    model = tmp_path / "runs" / run_id / "best_model.zip"
    saved = model.read_bytes()
    model.unlink()  # a checkout that keeps large models out of git: the run stays finished
    third = run_grid(specs, tmp_path, workers=1, stream=io.StringIO())
    assert third.skipped == [run_id] and not third.damaged and not third.finished
    model.write_bytes(saved[:-1])  # but a model that is there must be the one the record vouches for
    log = io.StringIO()
    fourth = run_grid(specs, tmp_path, workers=1, stream=log)
    assert fourth.damaged == [run_id] and "best_model.zip does not match its checksum" in log.getvalue()
    (tmp_path / "runs" / run_id / "trace.npz").unlink()  # a result file is required
    log = io.StringIO()
    fifth = run_grid(specs, tmp_path, workers=1, stream=log)
    assert fifth.damaged == [run_id] and "trace.npz is missing" in log.getvalue()


def _report_files(out: Path) -> dict[str, bytes]:
    names = ["report.md", "summary.json", "episodes.csv", "runs.jsonl"]
    return {name: (out / name).read_bytes() for name in names} | {
        path.name: path.read_bytes() for path in sorted((out / "figures").glob("*.png"))
    }


def test_report_only_trains_nothing_and_rebuilds_the_same_report_byte_for_byte(tmp_path: Path) -> None:
    argv = [*TINY, "--seeds", "1", "--workers", "1", "--out", str(tmp_path)]
    assert main(argv) == 0
    made = _report_files(tmp_path)
    assert len(made) == 4 + 6  # and six figures: training, rewards, actions, activation, the claim's looks and seeds
    records = {p: p.stat().st_mtime_ns for p in (tmp_path / "records").glob("*.json")}
    for _ in range(2):
        assert main([*argv, "--report-only"]) == 0
        assert {p: p.stat().st_mtime_ns for p in (tmp_path / "records").glob("*.json")} == records
        again = _report_files(tmp_path)
        assert [name for name in made if again[name] != made[name]] == []
    report = made["report.md"].decode()
    (command,) = [line for line in report.splitlines() if line.startswith("- command:")]
    assert "wall time" not in report and "--workers" not in command and "--report-only" not in command
    assert "- runs: 2; core-hours:" in report and "- sittings: 1 " in report


def test_the_compute_log_comes_from_the_records(tmp_path: Path) -> None:
    from sb3_paramact.experiments.common.compute import compute_log

    machine = {"cpu": "C", "cpu_capability": "AVX2", "cpu_count": 2, "torch_threads": 1}
    versions = {"sb3-paramact": "0.3.0"}

    def record(command: str, invocation: str | None, train: float, total: float) -> dict[str, object]:
        return {"command": command, "invocation": invocation, "train_seconds": train, "total_seconds": total,
                "machine": machine, "versions": versions}  # fmt: skip

    records = [record("a", "t1", 3600, 5400), record("a", "t1", 1800, 1800), record("a", "t2", 0, 3600)]
    text = "\n".join(compute_log([*records, record("b", None, 360, 360)]))
    assert "runs: 4; core-hours: 3.10 in all, of which training 1.60 and final testing 1.50" in text
    assert "C [AVX2], 2 cores: 4 runs" in text and "sittings: 3" in text
    assert "| `a` | t1 | 2 | 2.00 | 0.3.0 |" in text and "| `b` | not recorded | 1 | 0.10 | 0.3.0 |" in text


def test_the_compute_log_counts_runs_trained_together_once() -> None:
    from sb3_paramact.experiments.common.compute import compute_log, run_seconds

    machine = {"cpu": "C", "cpu_capability": "AVX2", "cpu_count": 2, "torch_threads": 1}
    group = {"name": "stacked", "seeds": [0, 1, 2], "train_seconds": 3600.0}

    def member(total: float, **more: float) -> dict[str, object]:
        return {"command": "c", "invocation": "t", "train_seconds": 1200.0, "total_seconds": total,
                "engine": group, "machine": machine, "versions": {}, **more}  # fmt: skip

    # Records made before test_seconds: total_seconds ran from the group's start to each member's record.
    old = [member(3660.0), member(3720.0), member(3630.0)]
    assert run_seconds(old) == ([1200.0] * 3, [1230.0, 1260.0, 1230.0])
    log = "\n".join(compute_log(old))
    assert "runs: 3; core-hours: 1.03 in all, of which training 1.00 and final testing 0.03" in log
    new = [member(1230.0, test_seconds=30.0), member(1260.0, test_seconds=60.0)]
    assert run_seconds(new) == ([1200.0] * 2, [1230.0, 1260.0])


def test_the_report_s_command_leaves_out_how_the_grid_ran() -> None:
    from sb3_paramact.experiments.compare.command import grid_command

    given = ["--preset", "quick", "--workers", "2", "--backend=ray", "--out", "x", "--report-only"]
    assert grid_command(given) == "sb3-paramact compare --preset quick --out x"


def test_a_record_s_command_names_folders_inside_the_working_directory_relative_to_it(tmp_path: Path) -> None:
    from sb3_paramact.experiments.common.options import portable_argv

    inside, outside = tmp_path / "repo", tmp_path / "elsewhere"
    (inside / "results").mkdir(parents=True)
    given = ["--out", str(inside / "results" / "x"), f"--conf-file={inside / 'tuned.yml'}", "--seeds", "3"]
    assert portable_argv(given, inside) == ["--out", "results/x", "--conf-file=tuned.yml", "--seeds", "3"]
    assert portable_argv(["--out", str(outside / "x"), "--out", "results/y"], inside) == [
        "--out",
        str(outside / "x"),
        "--out",
        "results/y",
    ]
    assert portable_argv([str(inside)], inside) == ["."]


def test_summary_floats_keep_twelve_digits_so_another_cpu_s_last_digits_write_the_same_file() -> None:
    from sb3_paramact.experiments.compare.report import rounded

    # LunarLander's 8th-look boundary and plan as two machines computed them (paper-lite, 2026-12-24 and -25).
    noisy = {"bounds": [2.3547857323001558, 2.3547857323001553], "plan": {"p": 0.012500262471510794}, "n": 3}
    out = rounded({**noisy, "q": (0.012500262471510785,), "nan": math.nan, "name": "x"})
    assert out["bounds"] == [2.35478573230, 2.35478573230] and out["plan"]["p"] == out["q"][0] == 0.0125002624715
    assert out["n"] == 3 and math.isnan(out["nan"]) and out["name"] == "x"
    for summary in sorted(Path(__file__).resolve().parents[1].glob("results/**/summary.json")):
        committed = json.loads(summary.read_text())
        assert json.dumps(rounded(committed), sort_keys=True) == json.dumps(committed, sort_keys=True), summary


def test_the_header_counts_the_seeds_the_report_holds() -> None:
    from types import SimpleNamespace

    from sb3_paramact.experiments.compare.command import seeds_per_variant

    def specs(env: str, variant: str, n: int) -> list[Any]:
        return [SimpleNamespace(env_id=env, variant=variant, reported_as=variant, seed=s) for s in range(n)]

    alike = specs("A-v0", "param", 5) + specs("A-v0", "classic", 5) + specs("B-v0", "param", 5)
    assert seeds_per_variant(alike) == 5
    grown = specs("Lunar-v3", "param", 10) + specs("Lunar-v3", "classic", 10) + specs("Walker-v3", "param", 5)
    assert seeds_per_variant(grown) == "Lunar-v3 10; Walker-v3 5"
    uneven = specs("A-v0", "param", 7) + specs("A-v0", "classic", 6)
    assert seeds_per_variant(uneven) == "A-v0 param 7, classic 6"


def test_the_report_states_each_env_s_own_budget(tmp_path: Path) -> None:
    from sb3_paramact.experiments.compare.presets import PRESETS

    # --report-only wants a folder that holds a record of the grid: an unfinished (damaged) one will do here.
    (tmp_path / "records").mkdir()
    for envs in ([], ["--envs", "Pendulum-v1"]):
        spec = grid_from_args(build_parser().parse_args(["--preset", "paper-lite", *envs]))[1][0]
        open_store(tmp_path).path(spec.run_id).write_text("{}")
    assert main(["--preset", "paper-lite", "--report-only", "--out", str(tmp_path)]) == 0
    header = (tmp_path / "report.md").read_text().split("\n\n")[1]
    for env, changes in PRESETS["paper-lite"].env_overrides.items():
        line = next(line for line in header.splitlines() if line.startswith(f"- overrides for {env}:"))
        assert f"'n_timesteps': {changes['n_timesteps']}" in line and "'net_arch'" in line
    assert main(["--preset", "paper-lite", "--envs", "Pendulum-v1", "--report-only", "--out", str(tmp_path)]) == 0
    assert "overrides for" not in (tmp_path / "report.md").read_text()


def test_a_report_of_part_of_a_folder_s_runs_goes_to_its_own_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, part = tmp_path / "grid", tmp_path / "grid" / "classic-only"
    argv = [*TINY, "--seeds", "1", "--workers", "1", "--out", str(out)]
    assert main(argv) == 0
    whole = (out / "report.md").read_text()
    assert main([*argv, "--variants", "classic", "--report-only", "--report-dir", str(part)]) == 0
    assert (out / "report.md").read_text() == whole  # the folder's own report is left as it was
    report = (part / "report.md").read_text()
    assert "finished runs: 1 of 1" in report and "| Learnable Tanh (param) | not run |" in report
    assert "![action traces](figures/Pendulum-v1_actions.png)" in report
    assert (part / "figures" / "Pendulum-v1_actions.png").is_file() and not (part / "records").exists()
    assert [json.loads(line)["config"]["variant"] for line in (part / "runs.jsonl").read_text().splitlines()] == [
        "classic"
    ]
    (tmp_path / "file").write_text("")
    with pytest.raises(SystemExit):
        main([*argv, "--report-only", "--report-dir", str(tmp_path / "file")])
    assert "--report-dir" in capsys.readouterr().err


def test_the_field_s_variants_run_beside_the_paper_s_pair(tmp_path: Path) -> None:
    variants = ["classic", "param-caps", "mlp", "param-lockstep"]
    argv = [*TINY, "--seeds", "2", "--n-timesteps", "200", "--variants", *variants, "--workers", "2"]
    assert main([*argv, "--out", str(tmp_path)]) == 0
    records = {r["config"]["variant"]: r for r in map(json.loads, (tmp_path / "runs.jsonl").read_text().splitlines())}
    assert records["param-caps"]["config"]["algo"] == "caps_ddpg"
    assert records["param-caps"]["config"]["settings"]["caps_temporal_weight"] > 0
    assert records["mlp"]["policy_class"] == "TD3Policy"
    callbacks = records["param-lockstep"]["config"]["settings"]["callback"]
    assert {"sb3_paramact.schedule.LockUnlockSchedule": {"trunk_steps": 20, "head_steps": 20}} in callbacks
    model = tmp_path / "runs" / records["param-caps"]["run_id"] / "best_model.zip"
    from sb3_paramact.caps import CAPSDDPG

    assert CAPSDDPG.load(model).caps_temporal_weight > 0
    report = (tmp_path / "report.md").read_text()
    for line in ("| param-caps vs classic | test reward |", "| mlp-caps vs mlp", "param + CAPS", "SB3 MlpPolicy"):
        assert (line in report) == (line != "| mlp-caps vs mlp"), line
    assert "| param-caps vs classic | CAPS smoothness Sm |" in report
    assert "No claim is declared for the pairs of this report" in report  # no param vs classic here
    summary = json.loads((tmp_path / "summary.json").read_text())["Pendulum-v1"]
    pair = summary["comparisons"]["param-caps vs classic"]["seed_caps_sm"]
    assert 0.0 <= pair["probability_better"][0] <= 1.0
    assert pair["role"] == "secondary" and pair["holm_p"] >= pair["welch_p"]


def test_until_decided_grows_the_claim_s_pair_a_round_at_a_time_and_resumes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from sb3_paramact.experiments.compare import claims

    # A Pendulum claim no 3 seeds can decide: looks at 2 and 3 seeds per variant.
    claim = claims.Claim(
        "Pendulum-v1", "param", "classic", "seed_scores", 1, 1e-6, "test", first=2, round=1, max_seeds=3
    )
    monkeypatch.setattr(claims, "CLAIMS", (claim,))
    argv = [*TINY, "--n-timesteps", "200", "--workers", "1", "--out", str(tmp_path)]
    argv[argv.index("--seeds") + 1] = "0,1"
    assert main([*argv, "--until-decided"]) == 0
    records = [json.loads(line) for line in (tmp_path / "runs.jsonl").read_text().splitlines()]
    assert sorted((r["config"]["variant"], r["config"]["seed"]) for r in records) == [
        (v, s) for v in ("classic", "param") for s in (0, 1, 2)
    ]
    err = capsys.readouterr().err
    assert "2 seeds finished, look at 2 seeds per variant: not decided; next round" in err
    assert "3 seeds finished, look at 3 seeds per variant" in err and "1 rounds of seeds" in err
    report = (tmp_path / "report.md").read_text()
    assert "| 2 | 3 |" in report and "finished runs: 6 of 6" in report
    # A new sitting trains nothing more, and a rebuild without the option reports the preset's seeds only.
    before = {p.name: p.stat().st_mtime_ns for p in _records(tmp_path)}
    assert main([*argv, "--until-decided"]) == 0
    assert "0 rounds of seeds" in capsys.readouterr().err
    assert {p.name: p.stat().st_mtime_ns for p in _records(tmp_path)} == before
    assert main([*argv, "--until-decided", "--report-only"]) == 0
    assert (tmp_path / "report.md").read_text().splitlines()[12:] == report.splitlines()[12:]


@pytest.mark.parametrize("algo", ["sac", "tqc", "crossq"])
def test_stochastic_algorithms_run_their_parameterised_and_classic_forms(algo: str, tmp_path: Path) -> None:
    argv = [*TINY, "--algo", algo, "--seeds", "1", "--n-timesteps", "200", "--variants", "param", "classic", "mlp"]
    assert main([*argv, "--workers", "1", "--out", str(tmp_path)]) == 0
    records = {r["config"]["variant"]: r for r in map(json.loads, (tmp_path / "runs.jsonl").read_text().splitlines())}
    assert records["param"]["policy_class"].startswith("ParamTanh") and algo in records["param"]["policy_class"].lower()
    assert records["classic"]["policy_class"].startswith("ClassicTanh")
    assert {r["config"]["algo"] for r in records.values()} == {algo}
    with np.load(tmp_path / "runs" / records["param"]["run_id"] / "trace.npz") as trace:
        assert trace["k"].shape == trace["actions"].shape  # the stochastic head's k along the episode


def test_ray_backend(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    args = build_parser().parse_args([*TINY, "--seeds", "1", "--variants", "param"])
    _, specs = grid_from_args(args)
    os.environ.setdefault("RAY_ENABLE_UV_RUN_RUNTIME_ENV", "0")
    result = run_grid(specs, tmp_path, workers=1, backend="ray", stream=io.StringIO())
    assert result.finished == [specs[0].run_id] and not result.failed


def test_the_report_names_the_release_layout_and_processor_of_its_records() -> None:
    from sb3_paramact.experiments.compare.report import provenance

    machine = {"cpu": "CPU X", "cpu_capability": "AVX2"}
    old = {"versions": {"sb3-paramact": "0.1.0"}, "machine": machine}
    new = {"versions": {"sb3-paramact": "0.2.0", "head-layout": "2"}, "machine": machine}
    text = provenance([old, new, new])
    assert text == (
        "sb3-paramact 0.1.0 (head layout 1) on CPU X [AVX2]: 1 runs; "
        "sb3-paramact 0.2.0 (head layout 2) on CPU X [AVX2]: 2 runs"
    )


def test_the_paper_s_training_regime_cuts_training_episodes_as_a_time_limit(tmp_path: Path) -> None:
    """Training episodes end at --train-episode-steps with a truncation (bootstrapped, not terminal); the
    evaluation and test episodes keep their own cap."""
    from sb3_paramact.experiments.compare.worker import training_env
    from sb3_paramact.zoo.building import build_model

    options = "--preset quick --seeds 0, --n-timesteps 130 --train-episode-steps 30 --max-steps 50 --variants param"
    settings = ["--set", "learning_starts=40", "--set", "policy_kwargs={net_arch: [8]}"]
    args = build_parser().parse_args([*options.split(), *settings])
    _, [spec] = grid_from_args(args)
    assert spec.train_episode_steps == 30 and spec.max_steps == 50
    model = build_model(spec.algo, training_env(spec), spec.settings, seed=0)
    model.learn(130)
    lengths = [info["l"] for info in model.ep_info_buffer]
    assert lengths == [30, 30, 30, 30]  # Pendulum's own limit is 200
    buffer = model.replay_buffer
    cut = np.arange(buffer.pos)[buffer.timeouts[: buffer.pos, 0] > 0]
    assert list(cut) == [29, 59, 89, 119]
    # SB3 samples done * (1 - timeout) as the terminal flag: a truncation is not a terminal state.
    assert not (buffer.dones * (1 - buffer.timeouts))[: buffer.pos].any()
    assert buffer.sample(buffer.pos).dones.sum() == 0
    # The test protocol is unchanged: an episode runs to --max-steps, past the training cut.
    from sb3_paramact.common.evaluation import evaluate_episodes

    [result] = evaluate_episodes(model, spec.env_id, [0], max_steps=spec.max_steps)
    assert result.length == 50


def test_runs_made_before_the_training_regime_option_keep_their_ids() -> None:
    args = build_parser().parse_args(["--preset", "quick", "--seeds", "0,", "--variants", "param"])
    _, [spec] = grid_from_args(args)
    assert "train_episode_steps" not in spec.to_dict()
    cut = RunSpec.from_dict({**spec.to_dict(), "train_episode_steps": 200})
    assert cut.to_dict()["train_episode_steps"] == 200 and cut.run_id != spec.run_id
    committed = Path(__file__).resolve().parents[1] / "results" / "paper-lite" / "records"
    if committed.is_dir():  # every committed record's config still hashes to its own run id
        for path in sorted(committed.glob("*.json"))[:4]:
            record = json.loads(path.read_text())
            assert RunSpec.from_dict(record["config"]).run_id == record["run_id"]


def test_the_stacked_engine_trains_a_cell_s_seeds_together_into_ordinary_runs(tmp_path: Path) -> None:
    out = tmp_path / "stacked"
    args = [*TINY, "--variants", "param", "--seeds", "3", "--workers", "1", "--out", str(out)]
    assert main([*args, "--engine", "stacked"]) == 0
    records = [json.loads(path.read_text()) for path in _records(out)]
    assert len(records) == 3
    sb3_ids = {spec.run_id for spec in grid_from_args(build_parser().parse_args(args))[1]}
    for record in records:
        assert record["config"]["engine"] == "stacked"
        assert record["engine"]["name"] == "stacked" and record["engine"]["seeds"] == [0, 1, 2]
        assert record["run_id"] not in sb3_ids  # the engine is part of what a run is: never pooled with sb3 runs
        assert record["total_seconds"] == record["train_seconds"] + record["test_seconds"]  # its share, counted once
        model = DDPG.load(out / "runs" / record["run_id"] / "best_model.zip", device="cpu")  # an ordinary SB3 file
        assert type(model.policy).__name__ == "ParamTanhPolicy"
    assert sum(r["train_seconds"] for r in records) == pytest.approx(records[0]["engine"]["train_seconds"])
    assert "stacked: each cell's seeds trained together" in (out / "report.md").read_text()
    # The same seed under SB3's learn: the engine's first evaluations are the same numbers, up to rounding.
    sb3_out = tmp_path / "sb3"
    assert main([*TINY, "--variants", "param", "--seeds", "2", "--workers", "1", "--out", str(sb3_out)]) == 0
    [alone] = [json.loads(path.read_text()) for path in _records(sb3_out) if "seed0" in path.name]
    [stacked] = [r for r in records if r["config"]["seed"] == 0]
    assert [c["mean"] for c in stacked["curve"]][:2] == pytest.approx([c["mean"] for c in alone["curve"]][:2], rel=1e-3)
    assert main([*args, "--engine", "stacked"]) == 0  # resumes: nothing left to train
    assert len(_records(out)) == 3
    table = engine_table(out, sb3_out)  # the two engines' per-seed scores, as two samples
    assert "| `Pendulum-v1` ddpg param | stacked vs sb3 | test reward | " in table and "(n=3)" in table
    with pytest.raises(ValueError, match="no records"):
        engine_table(out, tmp_path)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--variants", "param-caps"], "--engine stacked trains"),
        (["--set", "policy_kwargs={net_arch: [8], weight_norm: true}"], "weight_norm"),
    ],
)
def test_the_stacked_engine_refuses_what_it_cannot_train_before_training(
    extra: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([*TINY, "--engine", "stacked", *extra, "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out" / "records").exists()
