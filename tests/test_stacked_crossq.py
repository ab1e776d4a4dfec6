"""The stacked engine trains CrossQ as sb3-contrib does: update by update, and seed for seed over a short ``learn``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from sb3_contrib import CrossQ

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact.stacked import NotStackable, SeedStreams, StackedEngine, check_stackable
from sb3_paramact.stacked.batch_renorm import batch_renorm
from sb3_paramact.stacked.crossq_update import StackedCrossQ

#: float32 rounding: a batched product sums in another order than a single one (as for TD3, SAC and TQC).
ATOL = 5e-6

POLICIES = ["MlpPolicy", "ParamTanhPolicy", "ClassicTanhPolicy"]
ENT_COEFS: list[Any] = [0.1, "auto"]
NET_ARCH = {"pi": [16], "qf": [32]}


#: CrossQ's Adam (its betas) with an ``eps`` above float32's rounding noise of a gradient that is zero in exact
#: arithmetic (see :func:`_noise_driven`): Adam then cannot turn that noise into steps of ``lr``.
QUIET_ADAM = {"betas": (0.5, 0.999), "eps": 1e-4}


def _model(policy: str, seed: int, quiet: bool = True, **kwargs: Any) -> CrossQ:
    policy_kwargs: dict[str, Any] = {"net_arch": NET_ARCH, **kwargs.pop("policy_kwargs", {})}
    if quiet:
        policy_kwargs["optimizer_kwargs"] = QUIET_ADAM
    settings: dict[str, Any] = {"learning_starts": 1_000, "batch_size": 32, "policy_delay": 3}
    settings.update(kwargs)
    return CrossQ(policy, "Pendulum-v1", seed=seed, device="cpu", policy_kwargs=policy_kwargs, **settings)


def _filled(policy: str, seed: int, **kwargs: Any) -> CrossQ:
    """A model whose buffer holds 120 warm-up steps (no update yet)."""
    model = _model(policy, seed, **kwargs)
    model.learn(120)
    return model


def _optimizers(model: CrossQ) -> dict[str, th.optim.Optimizer]:
    found = {"actor": model.actor.optimizer, "critic": model.critic.optimizer}
    if model.ent_coef_optimizer is not None:
        found["ent_coef"] = model.ent_coef_optimizer
    return found


#: Below this ``sqrt(exp_avg_sq)`` a weight's gradients are float32 rounding noise (see :func:`_noise_driven`).
NOISE = 1e-7


def _noise_driven(model: CrossQ) -> dict[str, tuple[th.Tensor, float]]:
    """The weights whose gradient is rounding noise, and how far Adam may have moved them: ``lr`` a step.

    A bias ahead of a ReLU and a normalisation by batch statistics, on a unit active over the whole batch, has a
    gradient of exactly zero in exact arithmetic; in float32 it is noise of about 1e-9, under Adam's ``eps``, and
    Adam steps it by a noise-driven fraction of ``lr`` in either implementation (as SB3 on another CPU would).
    """
    found: dict[str, tuple[th.Tensor, float]] = {}
    for prefix, net in (("actor", model.actor), ("critic", model.critic)):
        optimizer = net.optimizer
        lr = optimizer.param_groups[0]["lr"]
        for name, param in net.named_parameters():
            state = optimizer.state.get(param)
            if state:
                found[f"{prefix}.{name}"] = (state["exp_avg_sq"].sqrt() < NOISE, lr * float(state["step"]))
    return found


def _max_difference(a: CrossQ, b: CrossQ, noise: bool = True) -> float:
    """The largest difference between two CrossQ models' weights, BatchRenorm statistics (``steps`` exactly), Adam
    moments and entropy coefficients; a weight whose gradients are rounding noise in ``b`` (:func:`_noise_driven`)
    counts as its difference beyond Adam's bound on its steps (``noise``) or as any weight (not ``noise``)."""
    ours, theirs = a.policy.state_dict(), b.policy.state_dict()
    assert ours.keys() == theirs.keys()
    noisy = _noise_driven(b) if noise else {}
    worst = 0.0
    for name, x in ours.items():
        difference = (x.double() - theirs[name].double()).abs()
        if name.endswith("steps"):
            assert th.equal(x, theirs[name]), name
        elif name in noisy:
            mask, bound = noisy[name]
            worst = max(worst, difference[~mask].max().item() if (~mask).any() else 0.0)
            worst = max(worst, (difference[mask] - bound).clamp(min=0).max().item() if mask.any() else 0.0)
        else:
            worst = max(worst, difference.max().item())
    own, other = _optimizers(a), _optimizers(b)
    assert own.keys() == other.keys()
    for name, optimizer in own.items():
        sa, sb = optimizer.state_dict()["state"], other[name].state_dict()["state"]
        assert sa.keys() == sb.keys() and sa, name
        for key in sa:
            worst = max(worst, *((sa[key][k] - sb[key][k]).abs().max().item() for k in sa[key]))
        assert optimizer.param_groups[0]["betas"] == other[name].param_groups[0]["betas"]
    if a.log_ent_coef is not None:
        assert b.log_ent_coef is not None
        worst = max(worst, (a.log_ent_coef - b.log_ent_coef).abs().max().item())
    return worst


CASES = [(p, e) for p in POLICIES for e in ENT_COEFS]


@pytest.mark.parametrize(("policy", "ent_coef"), CASES, ids=str)
@pytest.mark.parametrize("warmup", [100_000, 4], ids=["warm-up", "renormalised"])
@pytest.mark.parametrize("quiet", [True, False], ids=["quiet-adam", "crossq-adam"])
def test_updates_equal_crossq_train_for_every_seed(policy: str, ent_coef: Any, warmup: int, quiet: bool) -> None:
    n = 3
    kwargs = {"ent_coef": ent_coef, "quiet": quiet, "policy_kwargs": {"renorm_warmup_steps": warmup}}
    ours = [_filled(policy, s, **kwargs) for s in range(n)]
    theirs = [_filled(policy, s, **kwargs) for s in range(n)]
    streams = SeedStreams()
    for s in range(n):
        np.random.seed(100 + s)
        th.manual_seed(100 + s)
        streams.capture()
    group = StackedCrossQ(ours, streams)
    group.train(gradient_steps=5, batch_size=32)
    group.train(gradient_steps=4, batch_size=32)  # the delay of 3 counts on across the calls
    for s, reference in enumerate(theirs):
        np.random.seed(100 + s)
        th.manual_seed(100 + s)
        reference.train(gradient_steps=5, batch_size=32)
        reference.train(gradient_steps=4, batch_size=32)
        assert ours[s]._n_updates == reference._n_updates == 9
        assert reference.actor.optimizer.param_groups[0]["betas"] == (0.5, 0.999)  # CrossQ's, not Adam's
        if quiet:
            assert _max_difference(ours[s], reference, noise=False) < ATOL
        else:
            # CrossQ's own eps: the weights Adam steps on noise are held to Adam's bound on their steps; those steps
            # then move the evaluation-mode actions, so the later updates differ beyond rounding too.
            assert _max_difference(ours[s], reference) < 1e-2
        rel = 1e-4 if quiet else 1e-2
        for key in ("train/critic_loss", "train/actor_loss", "train/ent_coef"):
            assert ours[s].logger.name_to_value[key] == pytest.approx(reference.logger.name_to_value[key], rel=rel)
        if ent_coef == "auto":
            key = "train/ent_coef_loss"
            assert ours[s].logger.name_to_value[key] == pytest.approx(reference.logger.name_to_value[key], rel=rel)
        # each seed drew what CrossQ draws: the streams are left where CrossQ's train leaves them
        assert th.equal(streams._states[s].torch, th.get_rng_state())
        assert int(reference.critic.qf0[0].steps) == 9  # one joint pass per update
        assert int(reference.actor.latent_pi[0].steps) == 3  # one actor pass per delayed update


def test_updates_without_batch_renorm_equal_crossq_train() -> None:
    kwargs: dict[str, Any] = {"policy_kwargs": {"batch_norm": False}}
    ours, reference = _filled("ParamTanhPolicy", 0, **kwargs), _filled("ParamTanhPolicy", 0, **kwargs)
    streams = SeedStreams()
    np.random.seed(100)
    th.manual_seed(100)
    streams.capture()
    StackedCrossQ([ours], streams).train(gradient_steps=4, batch_size=32)
    np.random.seed(100)
    th.manual_seed(100)
    reference.train(gradient_steps=4, batch_size=32)
    assert not [name for name, _ in reference.policy.named_buffers() if name.endswith("ra_mean")]
    for x, y in zip(ours.policy.state_dict().values(), reference.policy.state_dict().values(), strict=True):
        assert (x - y).abs().max().item() < ATOL


def test_a_frozen_trunk_keeps_its_statistics_in_the_stack() -> None:
    """Head-only fine-tuning: the package's CrossQ actor keeps a frozen trunk's BatchRenorm in evaluation mode."""
    from sb3_paramact.heads.freezing import freeze_trunk

    ours, reference = _filled("ParamTanhPolicy", 0), _filled("ParamTanhPolicy", 0)
    for model in (ours, reference):
        freeze_trunk(model)
    before = {k: v.clone() for k, v in ours.actor.state_dict().items() if not k.startswith("head.")}
    streams = SeedStreams()
    np.random.seed(100)
    th.manual_seed(100)
    streams.capture()
    StackedCrossQ([ours], streams).train(gradient_steps=6, batch_size=32)
    np.random.seed(100)
    th.manual_seed(100)
    reference.train(gradient_steps=6, batch_size=32)
    for key, value in ours.actor.state_dict().items():
        if not key.startswith("head."):
            assert th.equal(value, before[key]), key
    assert _max_difference(ours, reference, noise=False) < ATOL


def test_stacked_batch_renorm_renormalises_per_seed_by_its_own_step_count() -> None:
    """Two seeds, one past its warm-up and one not: each is its own layer, values, statistics and gradients."""
    from sb3_contrib.common.torch_layers import BatchRenorm1d

    th.manual_seed(0)
    layers = [BatchRenorm1d(4, warmup_steps=2) for _ in range(2)]
    for layer, steps in zip(layers, (5, 1), strict=True):
        layer.steps.fill_(steps)
        layer.ra_mean.normal_()
        layer.ra_var.uniform_(0.5, 2.0)
        layer.scale.data.uniform_(0.5, 1.5)
    x = th.randn(2, 16, 4, requires_grad=True)
    params = {
        name: th.stack([dict(layer.named_parameters())[name].detach() for layer in layers])
        for name in ("scale", "bias")
    }
    params.update(
        {
            name: th.stack([dict(layer.named_buffers())[name].clone() for layer in layers])
            for name in ("ra_mean", "ra_var", "steps")
        }
    )
    stacked = batch_renorm(layers[0], params, x)
    stacked.square().sum().backward()
    assert x.grad is not None
    for i, layer in enumerate(layers):
        mine = x.detach()[i].clone().requires_grad_(True)
        alone = layer(mine)
        alone.square().sum().backward()
        assert th.allclose(stacked[i], alone, atol=1e-6)
        assert th.allclose(x.grad[i], mine.grad, atol=1e-5)  # type: ignore[arg-type]
        for name in ("ra_mean", "ra_var"):
            assert th.allclose(params[name][i], getattr(layer, name), atol=1e-7)
        assert int(params["steps"][i]) == int(layer.steps)


#: Each policy with each entropy coefficient.
LEARN_CASES = CASES


@pytest.mark.parametrize(("policy", "ent_coef"), LEARN_CASES, ids=str)
def test_a_seed_reproduces_its_own_learn(policy: str, ent_coef: Any) -> None:
    steps, seeds = 300, [3, 5]

    def make(seed: int) -> CrossQ:
        return _model(policy, seed, learning_starts=50, ent_coef=ent_coef)

    engine = StackedEngine.build(make, seeds)
    engine.learn(steps)
    for model, seed in zip(engine.models, seeds, strict=True):
        reference = make(seed)
        reference.learn(steps)
        assert model.num_timesteps == reference.num_timesteps == steps
        assert model._n_updates == reference._n_updates == steps - 50
        # The warm-up's random actions are the same numbers; afterwards rounding moves the actions slightly, and
        # CrossQ's normalisation by batch statistics amplifies it more than SAC's or TQC's networks: over 250 updates
        # the worst seen drift is 2.3e-3 in an action, 1.2e-2 in a critic bias and 0.26 in a critic Adam moment of 1.4
        # (most seeds stay within 1e-5). That seed, alone in a stack, stays within 6e-6 of CrossQ over all 300 steps,
        # and its numbers do not depend on the other seed (test_a_seed_does_not_depend_on_the_others): the drift
        # is the rounding of a two-seed batched product.
        np.testing.assert_array_equal(model.replay_buffer.actions[:50], reference.replay_buffer.actions[:50])
        np.testing.assert_allclose(
            model.replay_buffer.actions[:steps], reference.replay_buffer.actions[:steps], atol=1e-2
        )
        for name in ("critic.qf0.0.steps", "actor.latent_pi.0.steps"):
            assert th.equal(model.policy.state_dict()[name], reference.policy.state_dict()[name])
        assert _max_difference(model, reference) < 0.5


def test_a_seed_does_not_depend_on_the_others() -> None:
    """Seed 3's run is the same, bit for bit, next to seed 5 or seed 7: nothing crosses between seeds."""

    def make(seed: int) -> CrossQ:
        return _model("MlpPolicy", seed, learning_starts=50, ent_coef="auto")

    runs = []
    for partner in (5, 7):
        engine = StackedEngine.build(make, [3, partner])
        engine.learn(150)
        runs.append((engine.models[0].policy.state_dict(), engine.models[0].replay_buffer.actions[:150].copy()))
    (first, first_actions), (second, second_actions) = runs
    np.testing.assert_array_equal(first_actions, second_actions)
    for name, value in first.items():
        assert th.equal(value, second[name]), name


def test_a_saved_stacked_crossq_model_loads_with_its_statistics(tmp_path: Path) -> None:
    engine = StackedEngine.build(lambda s: _model("ParamTanhPolicy", s, learning_starts=50), [0, 1])
    engine.learn(120)
    model = engine.models[1]
    model.save(tmp_path / "m.zip")
    loaded = CrossQ.load(tmp_path / "m.zip", device="cpu")
    assert model.log_ent_coef is not None and loaded.log_ent_coef is not None
    assert th.equal(loaded.log_ent_coef, model.log_ent_coef)
    assert int(loaded.critic.qf0[0].steps) == 70
    assert th.equal(loaded.critic.qf0[0].ra_mean, model.critic.qf0[0].ra_mean)
    assert not th.equal(loaded.critic.qf0[0].ra_mean, th.zeros_like(loaded.critic.qf0[0].ra_mean))
    # the actor and the coefficient step on every third update: 70 // 3
    assert int(loaded.ent_coef_optimizer.state_dict()["state"][0]["step"]) == 23  # type: ignore[union-attr]


def test_what_the_engine_cannot_run_for_crossq_is_refused_by_name() -> None:
    with pytest.raises(NotStackable, match="use_sde"):
        StackedEngine.build(lambda s: _model("MlpPolicy", s, use_sde=True), [0, 1])
    with pytest.raises(NotStackable, match="use_sde"):
        check_stackable(_model("ParamTanhPolicy", 0, use_sde=True))
    model = _model("MlpPolicy", 0, policy_kwargs={"activation_fn": th.nn.PReLU})
    with pytest.raises(NotStackable, match="BatchRenorm in an actor's or critic's layers, got PReLU"):
        check_stackable(model)
    for policy in POLICIES:
        check_stackable(_model(policy, 0))
        check_stackable(_model(policy, 0, policy_kwargs={"batch_norm": False}))


def test_compare_trains_a_crossq_cell_stacked_into_ordinary_crossq_runs(tmp_path: Path) -> None:
    from sb3_paramact.experiments.compare.command import main

    out = tmp_path / "out"
    tiny = ["--algo", "crossq", "--variants", "param", "--seeds", "2", "--n-timesteps", "200", "--trials", "1"]
    tiny += ["--episodes", "1", "--max-steps", "40", "--eval-freq", "100", "--set", "learning_starts=50"]
    tiny += ["--set", "policy_kwargs={net_arch: [16]}"]
    assert main([*tiny, "--engine", "stacked", "--workers", "1", "--out", str(out)]) == 0
    records = [json.loads(path.read_text()) for path in sorted((out / "records").glob("*.json"))]
    assert len(records) == 2
    for record in records:
        assert record["config"]["algo"] == "crossq" and record["engine"]["name"] == "stacked"
        assert record["engine"]["seeds"] == [0, 1]
        model = CrossQ.load(out / "runs" / record["run_id"] / "best_model.zip", device="cpu")  # an ordinary file
        assert type(model.policy).__name__ == "ParamTanhCrossQPolicy"
