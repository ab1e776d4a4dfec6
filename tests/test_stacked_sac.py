"""The stacked engine trains SAC as SAC does: update by update, and seed for seed over a short ``learn``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3 import A2C, SAC

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact.stacked import NotStackable, SeedStreams, StackedEngine, StackedSAC, check_stackable

#: float32 rounding: a batched product sums in another order than a single one (as for TD3).
ATOL = 5e-6

POLICIES = ["MlpPolicy", "ParamTanhPolicy", "ClassicTanhPolicy"]
ENT_COEFS: list[Any] = [0.1, "auto"]


def _model(policy: str, seed: int, **kwargs: Any) -> SAC:
    settings: dict[str, Any] = {"learning_starts": 1_000, "batch_size": 32, "policy_kwargs": {"net_arch": [16]}}
    settings.update(kwargs)
    return SAC(policy, "Pendulum-v1", seed=seed, device="cpu", **settings)


def _filled(policy: str, seed: int, **kwargs: Any) -> SAC:
    """A model whose buffer holds 120 warm-up steps (no update yet)."""
    model = _model(policy, seed, **kwargs)
    model.learn(120)
    return model


def _optimizers(model: SAC) -> dict[str, th.optim.Optimizer]:
    found = {"actor": model.actor.optimizer, "critic": model.critic.optimizer}
    if model.ent_coef_optimizer is not None:
        found["ent_coef"] = model.ent_coef_optimizer
    return found


def _max_difference(a: SAC, b: SAC) -> float:
    """The largest difference between two SAC models' weights, Adam moments and entropy coefficients."""
    worst = max(
        (x - y).abs().max().item()
        for x, y in zip(a.policy.state_dict().values(), b.policy.state_dict().values(), strict=True)
    )
    ours, theirs = _optimizers(a), _optimizers(b)
    assert ours.keys() == theirs.keys()
    for name, optimizer in ours.items():
        sa, sb = optimizer.state_dict()["state"], theirs[name].state_dict()["state"]
        assert sa.keys() == sb.keys() and sa, name
        for key in sa:
            worst = max(worst, *((sa[key][k] - sb[key][k]).abs().max().item() for k in sa[key]))
    if a.log_ent_coef is not None:
        assert b.log_ent_coef is not None
        worst = max(worst, (a.log_ent_coef - b.log_ent_coef).abs().max().item())
    return worst


CASES = [(policy, ent_coef) for policy in POLICIES for ent_coef in ENT_COEFS] + [
    ("ParamTanhPolicy", "auto_0.5"),
    ("ParamTanhPolicy", {"policy_kwargs": {"net_arch": [16], "branch_from": "features", "squash": "sigmoid"}}),
]


def _case_kwargs(case: Any) -> dict[str, Any]:
    return dict(case) if isinstance(case, dict) else {"ent_coef": case}


@pytest.mark.parametrize(("policy", "case"), CASES, ids=str)
def test_updates_equal_sb3_train_for_every_seed(policy: str, case: Any) -> None:
    n, kwargs = 3, {**_case_kwargs(case), "target_update_interval": 2}
    ours = [_filled(policy, s, **kwargs) for s in range(n)]
    theirs = [_filled(policy, s, **kwargs) for s in range(n)]
    streams = SeedStreams()
    for s in range(n):
        np.random.seed(100 + s)
        th.manual_seed(100 + s)
        streams.capture()
    group = StackedSAC(ours, streams)
    group.train(gradient_steps=5, batch_size=32)
    group.train(gradient_steps=3, batch_size=32)  # odd counts: the target interval restarts in each call
    for s, reference in enumerate(theirs):
        np.random.seed(100 + s)
        th.manual_seed(100 + s)
        reference.train(gradient_steps=5, batch_size=32)
        reference.train(gradient_steps=3, batch_size=32)
        assert ours[s]._n_updates == reference._n_updates == 8
        assert _max_difference(ours[s], reference) < ATOL
        for key in ("train/critic_loss", "train/actor_loss", "train/ent_coef"):
            assert ours[s].logger.name_to_value[key] == pytest.approx(reference.logger.name_to_value[key], rel=1e-4)
        # each seed drew what SB3 draws: the streams are left where SB3's train leaves them
        assert th.equal(streams._states[s].torch, th.get_rng_state())


@pytest.mark.parametrize(("policy", "ent_coef"), [(p, e) for p in POLICIES for e in ENT_COEFS], ids=str)
def test_a_seed_reproduces_its_own_learn(policy: str, ent_coef: Any) -> None:
    steps, seeds = 300, [3, 5]

    def make(seed: int) -> SAC:
        return _model(policy, seed, learning_starts=50, ent_coef=ent_coef)

    engine = StackedEngine.build(make, seeds)
    engine.learn(steps)
    for model, seed in zip(engine.models, seeds, strict=True):
        reference = make(seed)
        reference.learn(steps)
        assert model.num_timesteps == reference.num_timesteps == steps
        assert model._n_updates == reference._n_updates == steps - 50
        # The warm-up's random actions are the same numbers; afterwards rounding moves the actions slightly.
        np.testing.assert_array_equal(model.replay_buffer.actions[:50], reference.replay_buffer.actions[:50])
        np.testing.assert_allclose(
            model.replay_buffer.actions[:steps], reference.replay_buffer.actions[:steps], atol=1e-3
        )
        assert _max_difference(model, reference) < 1e-3


def test_sb3_collect_rollouts_path_reproduces_learn_too() -> None:
    def make(seed: int) -> SAC:
        return _model("ParamTanhPolicy", seed, learning_starts=50)

    engine = StackedEngine.build(make, [0, 1], batched_actions=False)
    engine.learn(150)
    for seed, model in enumerate(engine.models):
        reference = make(seed)
        reference.learn(150)
        assert _max_difference(model, reference) < 1e-3


def test_a_saved_stacked_sac_model_loads_with_its_entropy_coefficient(tmp_path: Any) -> None:
    engine = StackedEngine.build(lambda s: _model("ParamTanhPolicy", s, learning_starts=50), [0, 1])
    engine.learn(120)
    model = engine.models[1]
    model.save(tmp_path / "m.zip")
    loaded = SAC.load(tmp_path / "m.zip", device="cpu")
    assert model.log_ent_coef is not None and loaded.log_ent_coef is not None
    assert th.equal(loaded.log_ent_coef, model.log_ent_coef)
    assert not th.equal(loaded.log_ent_coef, th.zeros(1))  # it trained: log(1) at the start
    saved = loaded.ent_coef_optimizer.state_dict()["state"][0]  # type: ignore[union-attr]
    assert int(saved["step"]) == 70


def test_what_the_engine_cannot_run_for_sac_is_refused_by_name() -> None:
    with pytest.raises(NotStackable, match="use_sde"):
        StackedEngine.build(lambda s: _model("MlpPolicy", s, use_sde=True), [0, 1])
    with pytest.raises(NotStackable, match="use_sde"):
        check_stackable(_model("ParamTanhPolicy", 0, use_sde=True))
    with pytest.raises(NotStackable, match="got A2C"):
        StackedEngine([A2C("MlpPolicy", "Pendulum-v1", device="cpu")], SeedStreams())
    check_stackable(_model("ClassicTanhPolicy", 0))


@pytest.mark.parametrize("algorithm", ["CAPSSAC", "CAPSTD3"])
def test_a_subclass_with_its_own_train_is_refused_by_name(algorithm: str) -> None:
    from sb3_paramact import caps

    model = getattr(caps, algorithm)("ParamTanhPolicy", "Pendulum-v1", device="cpu")
    with pytest.raises(NotStackable, match=f"{algorithm} has a train"):
        check_stackable(model)
    with pytest.raises(NotStackable, match=f"{algorithm} has a train"):
        StackedEngine([model], SeedStreams())


def test_a_new_group_starts_from_the_models_optimizer_states() -> None:
    ours = [_filled("ParamTanhPolicy", s) for s in range(2)]
    theirs = [_filled("ParamTanhPolicy", s) for s in range(2)]
    streams = SeedStreams()
    for s in range(2):
        th.manual_seed(200 + s)
        np.random.seed(200 + s)
        streams.capture()
    first = StackedSAC(ours, streams)
    first.train(gradient_steps=3, batch_size=32)
    first.close()
    StackedSAC(ours, streams).train(gradient_steps=2, batch_size=32)  # as a restack after a seed stops
    for s, reference in enumerate(theirs):
        th.manual_seed(200 + s)
        np.random.seed(200 + s)
        reference.train(gradient_steps=3, batch_size=32)
        reference.train(gradient_steps=2, batch_size=32)
        assert _max_difference(ours[s], reference) < ATOL


def test_compare_trains_a_sac_cell_stacked_into_ordinary_sac_runs(tmp_path: Path) -> None:
    from sb3_paramact.experiments.compare.command import main

    out = tmp_path / "out"
    tiny = ["--algo", "sac", "--variants", "param", "--seeds", "2", "--n-timesteps", "200", "--trials", "1"]
    tiny += ["--episodes", "1", "--max-steps", "40", "--eval-freq", "100", "--set", "learning_starts=50"]
    assert main([*tiny, "--engine", "stacked", "--workers", "1", "--out", str(out)]) == 0
    records = [json.loads(path.read_text()) for path in sorted((out / "records").glob("*.json"))]
    assert len(records) == 2
    for record in records:
        assert record["config"]["algo"] == "sac" and record["engine"]["name"] == "stacked"
        assert record["engine"]["seeds"] == [0, 1]
        model = SAC.load(out / "runs" / record["run_id"] / "best_model.zip", device="cpu")  # an ordinary SB3 file
        assert type(model.policy).__name__ == "ParamTanhSACPolicy"
