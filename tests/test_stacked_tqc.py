"""The stacked engine trains TQC as sb3-contrib does: update by update, and seed for seed over a short ``learn``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from sb3_contrib import TQC
from sb3_contrib.common.utils import quantile_huber_loss as contrib_quantile_huber_loss

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact.stacked import NotStackable, SeedStreams, StackedEngine, check_stackable, tqc_update
from sb3_paramact.stacked.allocator import MMAP_THRESHOLD
from sb3_paramact.stacked.tqc_update import StackedTQC, quantile_huber_loss

#: float32 rounding: a batched product sums in another order than a single one (as for TD3 and SAC).
ATOL = 5e-6

POLICIES = ["MlpPolicy", "ParamTanhPolicy", "ClassicTanhPolicy"]
ENT_COEFS: list[Any] = [0.1, "auto"]
DROPS = [1, 0]


def _model(policy: str, seed: int, drop: int = 1, **kwargs: Any) -> TQC:
    settings: dict[str, Any] = {
        "learning_starts": 1_000,
        "batch_size": 32,
        "top_quantiles_to_drop_per_net": drop,
        "policy_kwargs": {"net_arch": [16], "n_quantiles": 5, "n_critics": 2},
    }
    settings.update(kwargs)
    return TQC(policy, "Pendulum-v1", seed=seed, device="cpu", **settings)


def _filled(policy: str, seed: int, drop: int, **kwargs: Any) -> TQC:
    """A model whose buffer holds 120 warm-up steps (no update yet)."""
    model = _model(policy, seed, drop, **kwargs)
    model.learn(120)
    return model


def _optimizers(model: TQC) -> dict[str, th.optim.Optimizer]:
    found = {"actor": model.actor.optimizer, "critic": model.critic.optimizer}
    if model.ent_coef_optimizer is not None:
        found["ent_coef"] = model.ent_coef_optimizer
    return found


def _max_difference(a: TQC, b: TQC) -> float:
    """The largest difference between two TQC models' weights, Adam moments and entropy coefficients."""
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


CASES = [(p, e, d) for p in POLICIES for e in ENT_COEFS for d in DROPS]


@pytest.mark.parametrize(("policy", "ent_coef", "drop"), CASES, ids=str)
def test_updates_equal_tqc_train_for_every_seed(policy: str, ent_coef: Any, drop: int) -> None:
    n, kwargs = 3, {"ent_coef": ent_coef, "target_update_interval": 2}
    ours = [_filled(policy, s, drop, **kwargs) for s in range(n)]
    theirs = [_filled(policy, s, drop, **kwargs) for s in range(n)]
    streams = SeedStreams()
    for s in range(n):
        np.random.seed(100 + s)
        th.manual_seed(100 + s)
        streams.capture()
    group = StackedTQC(ours, streams)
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
        # each seed drew what TQC draws: the streams are left where TQC's train leaves them
        assert th.equal(streams._states[s].torch, th.get_rng_state())


def test_the_dropped_quantiles_change_the_update() -> None:
    """The drop is read from the models: with another drop the same data gives another critic."""
    streams = SeedStreams()
    th.manual_seed(7)
    np.random.seed(7)
    streams.capture()
    streams.capture()
    dropped, kept = _filled("MlpPolicy", 0, 2), _filled("MlpPolicy", 0, 0)
    StackedTQC([dropped], streams, [0]).train(gradient_steps=2, batch_size=32)
    StackedTQC([kept], streams, [1]).train(gradient_steps=2, batch_size=32)
    assert _max_difference(dropped, kept) > 1e-4


def test_the_quantile_loss_in_chunks_of_seeds_equals_it_in_one_piece() -> None:
    """Chunked as at large N (its pairwise tensors then stay below the mmap threshold): the same losses and
    gradients, bit for bit, and each seed's loss is sb3-contrib's."""
    generator = th.Generator().manual_seed(3)
    current = th.randn(7, 32, 2, 5, generator=generator, requires_grad=True)
    target = th.randn(7, 32, 1, 9, generator=generator)
    whole = quantile_huber_loss(current, target, seeds_per_chunk=7)
    (whole_grad,) = th.autograd.grad(whole.sum(), current)
    for seeds_per_chunk in (1, 3):
        chunked = quantile_huber_loss(current, target, seeds_per_chunk=seeds_per_chunk)
        (chunked_grad,) = th.autograd.grad(chunked.sum(), current)
        assert th.equal(chunked, whole) and th.equal(chunked_grad, whole_grad)
    for seed in range(7):  # sb3-contrib's loss and its autograd gradient, seed by seed
        expected = contrib_quantile_huber_loss(current[seed], target[seed] * 3, sum_over_quantiles=False)
        (expected_grad,) = th.autograd.grad(expected, current)
        ours = quantile_huber_loss(current, target * 3)
        (ours_grad,) = th.autograd.grad(ours[seed], current)
        assert th.allclose(ours[seed], expected, rtol=0, atol=ATOL)
        assert th.allclose(ours_grad, expected_grad, rtol=0, atol=1e-9) and ours_grad[seed].abs().max() > 1e-4
    with pytest.raises(ValueError, match="seeds_per_chunk"):
        quantile_huber_loss(current, target, seeds_per_chunk=0)
    with pytest.raises(ValueError, match="target must not require grad"):
        quantile_huber_loss(current, target.requires_grad_())


def test_the_default_chunk_keeps_each_pairwise_tensor_below_the_mmap_threshold(monkeypatch: Any) -> None:
    """At TQC's defaults (256 samples, 2 critics of 25 quantiles, 46 kept) 16 seeds go in two chunks of at most
    32 MiB of pairwise floats each; the losses are those of one piece."""
    sizes: list[int] = []
    one_piece = tqc_update._quantile_huber_loss

    def recording(current: th.Tensor, target: th.Tensor) -> th.Tensor:
        sizes.append(current[..., None].expand(*current.shape, target.shape[-1]).numel() * current.element_size())
        return one_piece(current, target)

    monkeypatch.setattr(tqc_update, "_quantile_huber_loss", recording)
    generator = th.Generator().manual_seed(5)
    current, target = th.randn(16, 256, 2, 25, generator=generator), th.randn(16, 256, 1, 46, generator=generator)
    losses = quantile_huber_loss(current, target)
    assert len(sizes) == 2 and max(sizes) <= MMAP_THRESHOLD
    assert th.equal(losses, one_piece(current, target))


#: Each policy with each entropy coefficient, and each coefficient with each drop (the update test has them all).
LEARN_CASES = [
    ("MlpPolicy", 0.1, 1),
    ("MlpPolicy", "auto", 0),
    ("ParamTanhPolicy", 0.1, 0),
    ("ParamTanhPolicy", "auto", 1),
    ("ClassicTanhPolicy", 0.1, 1),
    ("ClassicTanhPolicy", "auto", 0),
]


@pytest.mark.parametrize(("policy", "ent_coef", "drop"), LEARN_CASES, ids=str)
def test_a_seed_reproduces_its_own_learn(policy: str, ent_coef: Any, drop: int) -> None:
    steps, seeds = 300, [3, 5]

    def make(seed: int) -> TQC:
        return _model(policy, seed, drop, learning_starts=50, ent_coef=ent_coef)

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


def test_a_saved_stacked_tqc_model_loads_with_its_entropy_coefficient(tmp_path: Path) -> None:
    engine = StackedEngine.build(lambda s: _model("ParamTanhPolicy", s, learning_starts=50), [0, 1])
    engine.learn(120)
    model = engine.models[1]
    model.save(tmp_path / "m.zip")
    loaded = TQC.load(tmp_path / "m.zip", device="cpu")
    assert model.log_ent_coef is not None and loaded.log_ent_coef is not None
    assert th.equal(loaded.log_ent_coef, model.log_ent_coef)
    assert not th.equal(loaded.log_ent_coef, th.zeros(1))  # it trained: log(1) at the start
    assert int(loaded.ent_coef_optimizer.state_dict()["state"][0]["step"]) == 70  # type: ignore[union-attr]


def test_what_the_engine_cannot_run_for_tqc_is_refused_by_name() -> None:
    with pytest.raises(NotStackable, match="use_sde"):
        StackedEngine.build(lambda s: _model("MlpPolicy", s, use_sde=True), [0, 1])
    with pytest.raises(NotStackable, match="use_sde"):
        check_stackable(_model("ParamTanhPolicy", 0, use_sde=True))
    from stable_baselines3 import PPO

    with pytest.raises(NotStackable, match=r"TQC, CrossQ models and their subclasses .*; got PPO"):
        StackedEngine([PPO("MlpPolicy", "Pendulum-v1", device="cpu")], SeedStreams())
    from sb3_paramact.caps import CAPSTQC

    with pytest.raises(NotStackable, match="CAPSTQC has a train"):
        check_stackable(CAPSTQC("ParamTanhPolicy", "Pendulum-v1", device="cpu"))
    for policy in POLICIES:
        check_stackable(_model(policy, 0))


def test_compare_trains_a_tqc_cell_stacked_into_ordinary_tqc_runs(tmp_path: Path) -> None:
    from sb3_paramact.experiments.compare.command import main

    out = tmp_path / "out"
    tiny = ["--algo", "tqc", "--variants", "param", "--seeds", "2", "--n-timesteps", "200", "--trials", "1"]
    tiny += ["--episodes", "1", "--max-steps", "40", "--eval-freq", "100", "--set", "learning_starts=50"]
    tiny += ["--set", "policy_kwargs={net_arch: [16], n_quantiles: 5}"]
    assert main([*tiny, "--engine", "stacked", "--workers", "1", "--out", str(out)]) == 0
    records = [json.loads(path.read_text()) for path in sorted((out / "records").glob("*.json"))]
    assert len(records) == 2
    for record in records:
        assert record["config"]["algo"] == "tqc" and record["engine"]["name"] == "stacked"
        assert record["engine"]["seeds"] == [0, 1]
        model = TQC.load(out / "runs" / record["run_id"] / "best_model.zip", device="cpu")  # an ordinary file
        assert type(model.policy).__name__ == "ParamTanhTQCPolicy"
        assert model.critic.n_quantiles == 5
