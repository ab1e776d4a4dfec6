"""Tests of ``sb3-paramact adapt``: a tiny run end to end, resuming, a given model, and bad input."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from sb3_paramact.experiments.adapt.command import main
from sb3_paramact.experiments.adapt.config import eval_points

QUICK = ["--preset", "quick", "--gain", "0.5", "--bias", "0.1"]


def run_cli(*args: str, module: bool = False) -> subprocess.CompletedProcess[str]:
    command = (
        [sys.executable, "-m", "sb3_paramact", "adapt"]
        if module
        else [str(Path(sys.executable).parent / "sb3-paramact"), "adapt"]
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([*command, *args], capture_output=True, text=True, timeout=900, env=env)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    out = tmp_path_factory.mktemp("adapt") / "out"
    result = run_cli(*QUICK, "--out", str(out))
    assert result.returncode == 0, result.stderr
    return out, result


def test_tiny_run_produces_its_outputs(quick_run: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    out, result = quick_run
    for name in ("results.csv", "summary.md", "adapt.png", "config.json"):
        assert (out / name).is_file(), name
    assert (out / "adapt.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| param |" in result.stdout and "| classic |" in result.stdout
    assert "| param | head_only |" in result.stdout and "step 200 |" in result.stdout  # the table while adapting

    with (out / "results.csv").open() as file:
        rows = list(csv.DictReader(file))
    for variant in ("param", "classic"):
        for arm, steps in (
            ("before_change", ["0"]),
            ("no_adaptation", ["0", "100", "200"]),
            ("head_only", ["0", "100", "200"]),
            ("full", ["0", "100", "200"]),
        ):
            got = [r["adapt_step"] for r in rows if r["variant"] == variant and r["arm"] == arm]
            assert got == steps, (variant, arm, got)
        at_zero = {r["reward_mean"] for r in rows if r["variant"] == variant and r["adapt_step"] == "0"}
        assert len(at_zero) == 2  # before the change; and right after, shared by the three arms

    records = {p.stem: json.loads(p.read_text()) for p in (out / "records").glob("*.json")}
    assert sorted(records) == sorted(
        [f"{v}__seed1__{arm}" for v in ("param", "classic") for arm in ("baseline", "head_only", "full")]
        + [f"pretrain__{v}__seed1" for v in ("param", "classic")]
    )
    head, full = records["param__seed1__head_only"], records["param__seed1__full"]
    assert head["trunk_unchanged"] is True and full["trunk_unchanged"] is False
    assert head["trainable_parameters"]["actor_trainable"] == 4  # Pendulum: two 1x1 layers with biases
    assert full["trainable_parameters"]["actor_frozen"] == 0
    assert head["config"]["response"] == {"gain": 0.5, "bias": 0.1}
    assert {"sb3-paramact", "stable-baselines3", "torch", "gymnasium"} <= set(head["versions"])
    assert head["machine"]["cpu_count"] >= 1 and head["schema"] == 1
    assert [point["step"] for point in head["curve"]] == [100, 200]
    assert len(head["curve"][0]["episodes"]) == 2
    assert records["classic__seed1__head_only"]["trainable_parameters"]["actor_trainable"] == 4


def test_rerun_redoes_nothing_and_a_lost_cell_is_redone(
    quick_run: tuple[Path, subprocess.CompletedProcess[str]],
) -> None:
    out, _ = quick_run
    before = {p.name: p.stat().st_mtime_ns for p in (out / "records").glob("*.json")}
    model = out / "models" / "param__seed1.zip"
    model_time = model.stat().st_mtime_ns
    lost = out / "records" / "classic__seed1__full.json"
    lost_record = json.loads(lost.read_text())
    lost.unlink()

    result = run_cli(*QUICK, "--out", str(out), module=True)
    assert result.returncode == 0, result.stderr
    assert "1 runs to do" in result.stderr and "finished classic__seed1__full" in result.stderr
    assert "pretrain__" not in result.stderr.split("1 runs to do")[1]
    after = {p.name: p.stat().st_mtime_ns for p in (out / "records").glob("*.json")}
    assert {k: v for k, v in after.items() if k != lost.name} == {k: v for k, v in before.items() if k != lost.name}
    assert model.stat().st_mtime_ns == model_time
    # the redone cell starts from the same saved model with the same seed: the same result
    assert json.loads(lost.read_text())["curve"] == lost_record["curve"]

    changed = run_cli(*QUICK[:-2], "--out", str(out))
    assert changed.returncode == 2
    assert "different configuration" in changed.stderr and "response" in changed.stderr


def test_given_model_infers_its_variant(
    quick_run: tuple[Path, subprocess.CompletedProcess[str]], tmp_path: Path
) -> None:
    model = quick_run[0] / "models" / "classic__seed1.zip"
    result = run_cli("--preset", "quick", "--time-constant", "3", "--model", str(model), "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert "0 runs to do" in result.stderr  # no pre-training
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["variants"] == ["classic"] and config["models"] == {"classic": str(model.resolve())}
    assert sorted(p.stem for p in (tmp_path / "records").glob("*.json")) == [
        "classic__seed1__baseline",
        "classic__seed1__full",
        "classic__seed1__head_only",
    ]


def test_a_model_replaced_at_the_same_path_makes_its_cells_stale(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import torch as th
    from stable_baselines3 import DDPG

    from sb3_paramact.experiments.common.records import _canonical, sha256
    from sb3_paramact.zoo.building import build_model
    from sb3_paramact.zoo.registry import load_hyperparams

    model, out = tmp_path / "M.zip", tmp_path / "out"
    settings = load_hyperparams("ddpg", "Pendulum-v1", "classic", {"policy_kwargs": {"net_arch": [8]}})
    build_model("ddpg", "Pendulum-v1", settings, seed=0).save(model)  # untrained: only its content matters here
    argv = ["--preset", "quick", "--gain", "0.5", "--model", str(model), "--workers", "1", "--out", str(out)]
    assert main(argv) == 0
    records = sorted((out / "records").glob("*.json"))
    assert {json.loads(r.read_text())["model_sha256"] for r in records} == {sha256(model.read_bytes())}

    other = DDPG.load(model, device="cpu")  # another model of the same variant, saved over the first
    with th.no_grad():
        next(other.actor.parameters()).add_(0.5)
    other.save(model)
    capsys.readouterr()
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert err.count("stale cell") == 3 and f"stale cell classic__seed1__full: its model {model} has changed" in err
    assert {json.loads(r.read_text())["model_sha256"] for r in records} == {sha256(model.read_bytes())}
    times = [r.stat().st_mtime_ns for r in records]
    assert main(argv) == 0
    assert "stale cell" not in capsys.readouterr().err and [r.stat().st_mtime_ns for r in records] == times

    # A record from before model checksums is reused, and the command says so.
    record = json.loads(records[0].read_text())
    del record["model_sha256"]
    record["checksum"] = sha256(_canonical(record))
    records[0].write_text(json.dumps(record))
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "1 finished cells predate records that name their model by checksum" in err
    assert [r.stat().st_mtime_ns for r in records[1:]] == times[1:] and "model_sha256" not in records[0].read_text()


def test_adapting_writes_nothing_to_the_models_own_tensorboard_folder(
    quick_run: tuple[Path, subprocess.CompletedProcess[str]], tmp_path: Path
) -> None:
    from stable_baselines3 import DDPG

    # A model keeps the TensorBoard folder it was trained with; adapt must not recreate it.
    stale = tmp_path / "trained-with" / "tb"
    model = DDPG.load(quick_run[0] / "models" / "classic__seed1.zip", device="cpu")
    model.tensorboard_log = str(stale)
    model.save(tmp_path / "model.zip")
    result = run_cli("--preset", "quick", "--time-constant", "3", "--model", str(tmp_path / "model.zip"),
                     "--out", str(tmp_path / "out"))  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "out" / "records" / "classic__seed1__full.json").is_file()
    assert not stale.parent.exists()


def test_a_damaged_cell_is_named_and_redone(
    quick_run: tuple[Path, subprocess.CompletedProcess[str]], tmp_path: Path
) -> None:
    out = tmp_path / "copy"
    import shutil

    shutil.copytree(quick_run[0], out)
    record = out / "records" / "param__seed1__baseline.json"
    record.write_text("{}")
    result = run_cli(*QUICK, "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert f"damaged record {record}" in result.stderr and "1 runs to do" in result.stderr
    assert json.loads(record.read_text())["arm"] == "baseline"


def test_a_given_model_must_match_algo_and_env(
    quick_run: tuple[Path, subprocess.CompletedProcess[str]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = str(quick_run[0] / "models" / "param__seed1.zip")
    with pytest.raises(SystemExit):
        main(["--gain", "0.5", "--algo", "td3", "--model", model, "--out", str(tmp_path / "a")])
    assert "is a ddpg model, not --algo td3" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--gain", "0.5", "--env", "MountainCarContinuous-v0", "--model", model, "--out", str(tmp_path / "b")])
    assert "was trained with observation_space" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


@pytest.mark.parametrize("algo", ["sac", "crossq"])
def test_stochastic_heads_adapt(tmp_path: Path, algo: str) -> None:
    result = run_cli(
        "--preset", "quick", "--algo", algo, "--variants", "param", "--gain", "0.5", "--out", str(tmp_path)
    )
    assert result.returncode == 0, result.stderr
    head = json.loads((tmp_path / "records" / "param__seed1__head_only.json").read_text())
    assert head["trunk_unchanged"] is True and head["algo"] == algo
    assert head["trainable_parameters"]["actor_trainable"] == 4


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--gain", "0.5", "--algo", "a2c"], "invalid choice: 'a2c'"),
        (["--gain", "0.5", "--env", "CartPole-v1"], "--env must be one of ['Pendulum-v1'"),
        ([], "at least one of --gain, --bias"),
        (["--gain", "0.5,1"], "gain must be one number or 1"),
        (["--time-constant", "-1"], "time_constant (in steps) must be >= 0"),
        (["--saturation", "3"], "saturation must lie within the action bounds"),
        (["--gain", "x"], "--gain must be a number"),
        (["--gain", "0.5", "--variants", "param,tanh"], "--variants must be distinct names among ['classic', 'param']"),
        (["--gain", "0.5", "--seeds", "1,a"], "--seeds takes a count N (seeds 0..N-1) or a comma list"),
        (["--gain", "0.5", "--adapt-steps", "0"], "--adapt-steps must be an integer >= 1"),
        (["--gain", "0.5", "--eval-every", "500", "--adapt-steps", "100"], "must not exceed --adapt-steps"),
        (["--gain", "0.5", "--set", "learning_rat=1"], "unknown override key(s) ['learning_rat']"),
        (["--gain", "0.5", "--set", "batch_size"], "KEY=VALUE"),
        (["--gain", "0.5", "--set", "learning_rate=[1"], "--set learning_rate: '[1' is not valid YAML"),
        (["--gain", "0.5", "--model", "missing.zip"], "is not a file"),
    ],
)
def test_bad_input_fails_before_training(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([*args, "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_eval_points() -> None:
    assert eval_points(1000, 250) == [250, 500, 750, 1000]
    assert eval_points(1000, 300) == [300, 600, 900, 1000]
    assert eval_points(5, 5) == [5]


@pytest.fixture(scope="module")
def compare_grid(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished tiny ``compare`` grid: DDPG on Pendulum, seeds 0 and 1 of param and classic."""
    from sb3_paramact.experiments.compare.command import main as compare

    out = tmp_path_factory.mktemp("compare") / "grid"
    argv = ["--seeds", "2", "--n-timesteps", "300", "--trials", "1", "--episodes", "1", "--max-steps", "40",
            "--eval-freq", "150", "--eval-episodes", "1", "--set", "learning_starts=100",
            "--set", "policy_kwargs={net_arch: [8]}", "--workers", "1", "--bootstrap-reps", "50"]  # fmt: skip
    assert compare([*argv, "--out", str(out)]) == 0
    return out


def test_the_best_models_of_a_compare_grid_are_adapted_seed_by_seed(compare_grid: Path, tmp_path: Path) -> None:
    result = run_cli(*QUICK, "--seeds", "2", "--models-from", str(compare_grid), "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert "0 runs to do" in result.stderr  # nothing pre-trained: the grid's models are used
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["seeds"] == [0, 1] and config["variants"] == ["param", "classic"]
    assert "| param | full | " in result.stdout and "[" in result.stdout.split("| param | full | ")[1].split("\n")[0]
    for variant in ("param", "classic"):
        models = config["grid_models"][variant]
        assert sorted(models) == ["0", "1"] and models["0"] != models["1"]
        for seed, model in models.items():
            path = model["file"]  # relative to --models-from, with the checksum its record vouches for
            assert path.startswith(f"runs/Pendulum-v1__ddpg__{variant}__seed{seed}__")
            assert path.endswith("best_model.zip")
            record = json.loads((tmp_path / "records" / f"{variant}__seed{seed}__head_only.json").read_text())
            assert record["model_file"] == path and record["model_sha256"] == model["sha256"]


def test_a_grid_model_is_measured_on_the_grid_s_test_episodes_not_its_selection_ones(
    compare_grid: Path, tmp_path: Path
) -> None:
    # The grid tested each best model on one episode of at most 40 steps: the same measure before the change
    # (--seeds 1: seed 0).
    argv = [*QUICK, "--seeds", "1", "--eval-episodes", "1", "--max-steps", "40", "--adapt-steps", "100"]
    assert main([*argv, "--eval-every", "100", "--models-from", str(compare_grid), "--out", str(tmp_path)]) == 0
    for variant in ("param", "classic"):
        (grid_record,) = [
            json.loads(p.read_text()) for p in (compare_grid / "records").glob(f"*__{variant}__seed0__*.json")
        ]
        baseline = json.loads((tmp_path / "records" / f"{variant}__seed0__baseline.json").read_text())
        assert baseline["before"]["mean"] == grid_record["test_mean_reward"]
        assert baseline["config"]["eval_seeds"] == [e["test_seed"] for e in grid_record["episodes"]]


def test_a_grid_moved_elsewhere_resumes_without_redoing_a_cell(compare_grid: Path, tmp_path: Path) -> None:
    # A clone of the repository holds the same models at other paths: the cells and config.json are kept.
    argv = [*QUICK, "--seeds", "1", "--eval-episodes", "1", "--max-steps", "40", "--adapt-steps", "100",
            "--eval-every", "100", "--out", str(tmp_path / "out")]  # fmt: skip
    assert main([*argv, "--models-from", str(compare_grid)]) == 0
    records = {p.name: p.read_bytes() for p in (tmp_path / "out" / "records").glob("*.json")}
    config = (tmp_path / "out" / "config.json").read_bytes()
    moved = shutil.copytree(compare_grid, tmp_path / "clone" / "grid")
    assert main([*argv, "--models-from", str(moved)]) == 0
    assert {p.name: p.read_bytes() for p in (tmp_path / "out" / "records").glob("*.json")} == records
    assert (tmp_path / "out" / "config.json").read_bytes() == config
    with pytest.raises(SystemExit):  # another response is still another configuration
        main([*argv[:3], "0.7", *argv[4:], "--models-from", str(moved)])


def test_a_grid_model_names_no_temporary_tensorboard_folder(compare_grid: Path) -> None:
    # Each run trains with a TensorBoard folder under a temporary directory that is gone afterwards.
    models = sorted(compare_grid.glob("runs/*/best_model.zip"))
    assert len(models) == 4
    for path in models:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
        assert "policy_class" in data and data.get("tensorboard_log") is None, path


def test_a_grid_model_left_out_of_the_checkout_is_named(
    compare_grid: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    grid = tmp_path / "grid"
    shutil.copytree(compare_grid, grid)
    (lost,) = sorted(grid.glob("runs/*__classic__seed1__*/best_model.zip"))
    lost.unlink()
    with pytest.raises(SystemExit):
        main([*QUICK, "--models-from", str(grid), "--out", str(tmp_path / "out")])
    error = capsys.readouterr().err
    assert f"{lost} (of finished run" in error and "is not in this checkout" in error
    assert not (tmp_path / "out" / "records").exists()


def test_models_from_takes_only_what_the_grid_has(compare_grid: Path, tmp_path: Path) -> None:
    with pytest.raises(SystemExit):
        main([*QUICK, "--seeds", "0,5", "--models-from", str(compare_grid), "--out", str(tmp_path / "a")])
    with pytest.raises(SystemExit):
        main([*QUICK, "--algo", "td3", "--models-from", str(compare_grid), "--out", str(tmp_path / "b")])
    with pytest.raises(SystemExit):
        main([*QUICK, "--models-from", str(tmp_path), "--out", str(tmp_path / "c")])
    seeds = subprocess.run(
        [sys.executable, "-m", "sb3_paramact", "adapt", *QUICK, "--seeds", "0,5", "--models-from", str(compare_grid),
         "--out", str(tmp_path / "d")], capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    assert seeds.returncode == 2 and "--seeds [5] have no finished run of every variant" in seeds.stderr


def test_a_model_of_another_algorithm_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A SAC file with ``--algo td3``: the one-line error says which algorithm the file holds."""
    from stable_baselines3 import SAC

    SAC("ParamTanhPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8])).save(tmp_path / "sac.zip")
    with pytest.raises(SystemExit) as info:
        main(["--gain", "0.5", "--algo", "td3", "--model", str(tmp_path / "sac.zip"), "--out", str(tmp_path / "a")])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "is a sac model, not --algo td3" in err and "Traceback" not in err
