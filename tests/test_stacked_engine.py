"""The stacked engine is SB3: update by update, seed for seed, and in the files it saves."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th
from stable_baselines3 import DDPG, PPO, TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise

import sb3_paramact  # noqa: F401  (registers the policy names)
from sb3_paramact.stacked import NotStackable, SeedStreams, StackedEngine, StackedTD3
from sb3_paramact.stacked.streams import _probe_gauss, _singleton

ALGOS = {"td3": TD3, "ddpg": DDPG}
#: float32 rounding: a batched product sums in another order than a single one. After tens of updates the
#: weights of the engine and of SB3 differ by a few 1e-7 (measured up to 5e-7); the bound leaves room for 10x.
ATOL = 5e-6


def _model(algo: str, policy: str, seed: int, **kwargs: Any) -> Any:
    settings: dict[str, Any] = {"learning_starts": 1_000, "batch_size": 32, "policy_kwargs": {"net_arch": [16, 16]}}
    settings.update(kwargs)
    return ALGOS[algo](policy, "Pendulum-v1", seed=seed, **settings)


def _filled(algo: str, policy: str, seed: int, **kwargs: Any) -> Any:
    """A model whose buffer holds 300 warm-up steps (no update yet)."""
    model = _model(algo, policy, seed, **kwargs)
    model.learn(300)
    return model


def _max_difference(a: Any, b: Any) -> float:
    """The largest difference between two models' weights and Adam moments."""
    worst = max(
        (x - y).abs().max().item()
        for x, y in zip(a.policy.state_dict().values(), b.policy.state_dict().values(), strict=True)
    )
    for name in ("actor", "critic"):
        sa, sb = getattr(a, name).optimizer.state_dict()["state"], getattr(b, name).optimizer.state_dict()["state"]
        assert sa.keys() == sb.keys()
        for key in sa:
            worst = max(worst, *((sa[key][k] - sb[key][k]).abs().max().item() for k in sa[key]))
    return worst


CASES = [
    ("td3", "ParamTanhPolicy", 1, {}),
    ("td3", "ClassicTanhPolicy", 1, {}),
    ("td3", "MlpPolicy", 1, {}),
    ("ddpg", "ParamTanhPolicy", 1, {"policy_kwargs": {"net_arch": [16, 16], "branch_from": "features"}}),
    ("ddpg", "ClassicTanhPolicy", 1, {}),
    ("td3", "ParamTanhPolicy", 8, {}),
    ("ddpg", "ClassicTanhPolicy", 8, {}),
    ("ddpg", "ParamTanhPolicy", 8, {}),
    ("td3", "ParamTanhPolicy", 2, {"policy_kwargs": {"learned": "slope"}}),
    ("td3", "ParamTanhPolicy", 2, {"policy_kwargs": {"learned": "shift", "k_init": 2.0}}),
]


@pytest.mark.parametrize(("algo", "policy", "n", "kwargs"), CASES, ids=lambda c: str(c))
def test_updates_equal_sb3_train_for_every_seed(algo: str, policy: str, n: int, kwargs: dict[str, Any]) -> None:
    ours = [_filled(algo, policy, s, **kwargs) for s in range(n)]
    theirs = [_filled(algo, policy, s, **kwargs) for s in range(n)]
    streams = SeedStreams()
    for s in range(n):
        np.random.seed(100 + s)
        th.manual_seed(100 + s)
        streams.capture()
    group = StackedTD3(ours, streams)
    group.train(gradient_steps=7, batch_size=32)
    group.train(gradient_steps=5, batch_size=32)  # odd counts: TD3's policy delay falls across calls
    for s, reference in enumerate(theirs):
        np.random.seed(100 + s)
        th.manual_seed(100 + s)
        reference.train(gradient_steps=7, batch_size=32)
        reference.train(gradient_steps=5, batch_size=32)
        assert ours[s]._n_updates == reference._n_updates == 12
        assert _max_difference(ours[s], reference) < ATOL
        assert ours[s].logger.name_to_value["train/critic_loss"] == pytest.approx(
            reference.logger.name_to_value["train/critic_loss"], rel=1e-4
        )


class _Episodes(BaseCallback):
    """Keeps every finished training episode's return."""

    def __init__(self) -> None:
        super().__init__()
        self.returns: list[float] = []

    def _on_step(self) -> bool:
        self.returns += [info["episode"]["r"] for info in self.locals["infos"] if "episode" in info]
        return True


def _noisy(seed: int, algo: str = "td3", learning_starts: int = 200) -> Any:
    """A ParamTanh model on Pendulum with Gaussian exploration noise (numpy's global stream draws it)."""
    noise = NormalActionNoise(np.zeros(1), np.full(1, 0.3))
    return _model(algo, "ParamTanhPolicy", seed, learning_starts=learning_starts, action_noise=noise)


@pytest.mark.parametrize("batched_actions", [True, False], ids=["batched-actions", "sb3-collect_rollouts"])
def test_a_seed_reproduces_its_own_learn(batched_actions: bool) -> None:
    steps, seeds = 800, [3, 5]
    engine = StackedEngine.build(_noisy, seeds, batched_actions=batched_actions)
    ours = [_Episodes() for _ in seeds]
    engine.learn(steps, callbacks=ours)
    for model, seed, episodes in zip(engine.models, seeds, ours, strict=True):
        reference, theirs = _noisy(seed), _Episodes()
        reference.learn(steps, callback=theirs)
        assert model.num_timesteps == reference.num_timesteps == steps
        assert model._n_updates == reference._n_updates == steps - 200
        # The warm-up's random actions are the same numbers; afterwards rounding moves the actions by ~1e-6.
        np.testing.assert_array_equal(model.replay_buffer.actions[:200], reference.replay_buffer.actions[:200])
        np.testing.assert_allclose(
            model.replay_buffer.actions[:steps], reference.replay_buffer.actions[:steps], atol=1e-3
        )
        assert episodes.returns == pytest.approx(theirs.returns, rel=1e-3)
        assert len(episodes.returns) == steps // 200
        assert _max_difference(model, reference) < 1e-3


class _SaveAt(BaseCallback):
    """Saves the model at one step (as a checkpoint callback does, before that step's update) and keeps a copy."""

    def __init__(self, step: int, path: Path) -> None:
        super().__init__()
        self.step, self.path = step, path
        self.snapshot: dict[str, Any] = {}

    def _on_step(self) -> bool:
        if self.num_timesteps == self.step:
            self.model.save(self.path)
            self.snapshot = {
                "policy": {k: v.clone() for k, v in self.model.policy.state_dict().items()},
                "critic_optimizer": copy.deepcopy(self.model.critic.optimizer.state_dict()),
            }
        return True


def test_saved_files_are_ordinary_sb3_models_of_one_seed(tmp_path: Path) -> None:
    engine = StackedEngine.build(_noisy, [0, 1, 2])
    savers = [_SaveAt(260, tmp_path / f"seed{i}.zip") for i in range(3)]
    engine.learn(300, callbacks=savers)
    for model, saver in zip(engine.models, savers, strict=True):
        loaded = TD3.load(saver.path, device="cpu")
        assert loaded.policy_class is type(model.policy)
        for key, value in loaded.policy.state_dict().items():
            assert th.equal(value, saver.snapshot["policy"][key]), key
        saved_state = loaded.critic.optimizer.state_dict()["state"]
        assert saved_state and all(int(s["step"]) == 59 for s in saved_state.values())  # 60 updates, before the 60th
        for key, state in saved_state.items():
            assert th.equal(state["exp_avg"], saver.snapshot["critic_optimizer"]["state"][key]["exp_avg"])
        alone = tmp_path / "alone.zip"
        TD3.load(saver.path).save(alone)
        assert abs(saver.path.stat().st_size - alone.stat().st_size) < 2_000  # one seed's weights, not the stack's
        obs = np.zeros((4, 3), np.float32)
        reloaded = TD3.load(tmp_path / "end.zip") if model.save(tmp_path / "end.zip") is None else None
        assert reloaded is not None
        np.testing.assert_array_equal(
            reloaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
        )


def test_a_seed_that_stops_leaves_the_others_training() -> None:
    class StopAt(BaseCallback):
        def _on_step(self) -> bool:
            return self.num_timesteps < 250

    engine = StackedEngine.build(_noisy, [0, 1])
    engine.learn(400, callbacks=[StopAt(), None])
    assert engine.models[0].num_timesteps == 250
    assert engine.models[1].num_timesteps == 400
    assert engine.models[1]._n_updates == 200


def test_the_callers_random_streams_are_left_as_they_were() -> None:
    np.random.seed(7)
    th.manual_seed(7)
    engine = StackedEngine.build(_noisy, [0, 1])
    engine.learn(250)
    after = (np.random.rand(), th.rand(1).item())
    np.random.seed(7)
    th.manual_seed(7)
    assert after == (np.random.rand(), th.rand(1).item())


def test_numpy_streams_keep_the_gaussian_cache() -> None:
    assert _probe_gauss(_singleton()) is not None  # the fast path is the one in use here
    streams = SeedStreams()
    for seed in (3, 4):
        np.random.seed(seed)
        streams.capture()
    drawn = []
    for _ in range(3):  # one normal per block: every other one comes from the cache
        for i in (0, 1):
            with streams.active(i):
                drawn.append((i, float(np.random.normal()), int(np.random.randint(100))))
    for i, seed in enumerate((3, 4)):
        np.random.seed(seed)
        alone = [(i, float(np.random.normal()), int(np.random.randint(100))) for _ in range(3)]
        assert [d for d in drawn if d[0] == i] == alone


def test_what_the_engine_cannot_run_is_refused_by_name() -> None:
    with pytest.raises(NotStackable, match=r"\(DDPG is a TD3\); got PPO"):
        StackedEngine([PPO("MlpPolicy", "Pendulum-v1")], SeedStreams())
    with pytest.raises(ValueError, match="batch_size"):
        StackedEngine.build(lambda s: _model("td3", "MlpPolicy", s, batch_size=32 + s), [0, 1])
    with pytest.raises(NotStackable, match="gradient_steps"):
        StackedEngine.build(lambda s: _model("td3", "MlpPolicy", s, gradient_steps=-1), [0])
    with pytest.raises(NotStackable, match="weight_norm"):
        engine = StackedEngine.build(
            lambda s: _model("td3", "ParamTanhPolicy", s, learning_starts=10, policy_kwargs={"weight_norm": True}), [0]
        )
        engine.learn(20)
    with pytest.raises(ValueError, match="distinct"):
        StackedEngine.build(_noisy, [1, 1])


def test_a_callback_that_freezes_and_copies_weights_counts_as_under_learn() -> None:
    from sb3_paramact.heads.schedule import LockUnlockSchedule

    def make(seed: int) -> Any:
        return _noisy(seed, "ddpg", learning_starts=100)

    engine = StackedEngine.build(make, [0, 1])
    engine.learn(500, callbacks=[LockUnlockSchedule(150, 150), LockUnlockSchedule(150, 150)])
    for seed, model in enumerate(engine.models):
        reference = make(seed)
        reference.learn(500, callback=LockUnlockSchedule(150, 150))
        assert _max_difference(model, reference) < 1e-4


def _group(models: list[Any]) -> StackedTD3:
    """A stacked group of ``models``, each with the global random streams as they are now."""
    streams = SeedStreams()
    for _ in models:
        streams.capture()
    return StackedTD3(models, streams)


def test_optimizer_states_reach_the_models_when_read_or_closed() -> None:
    models = [_filled("td3", "ParamTanhPolicy", s) for s in range(2)]
    group = _group(models)
    group.train(gradient_steps=3, batch_size=32)
    stacked = group.critic_optimizer.state[next(iter(group.critic.params.values()))]["exp_avg"]
    read = models[1].critic.optimizer.state_dict()["state"][0]["exp_avg"]  # a save reads it this way
    assert th.equal(read, stacked[1])
    group.train(gradient_steps=2, batch_size=32)
    group.close()
    own = models[0].critic.optimizer.state[next(iter(models[0].critic.parameters()))]["exp_avg"]
    assert th.equal(own, stacked[0]) and not th.equal(own, read)
    before = own.clone()
    group.train(gradient_steps=1, batch_size=32)  # closed: the models' optimizers are no longer written
    after = models[0].critic.optimizer.state_dict()["state"][0]["exp_avg"]
    assert th.equal(after, before) and not th.equal(stacked[0], before)


def test_a_group_refuses_a_tensor_frozen_in_some_models_only() -> None:
    models = [_filled("ddpg", "ParamTanhPolicy", s) for s in range(2)]
    group = _group(models)
    group.train(gradient_steps=1, batch_size=32)
    first = next(iter(models[1].actor.parameters()))
    first.requires_grad_(False)
    with pytest.raises(ValueError, match="trains in some models and not in others"):
        group.train(gradient_steps=1, batch_size=32)
    next(iter(models[0].actor.parameters())).requires_grad_(False)
    group.train(gradient_steps=1, batch_size=32)  # frozen in both: the stacked tensor is frozen too
    assert not next(iter(group.actor.params.values())).requires_grad


def test_a_weight_changed_in_one_model_reaches_only_its_seed_of_the_stack() -> None:
    models = [_filled("ddpg", "ClassicTanhPolicy", s) for s in range(3)]
    group = _group(models)
    group.train(gradient_steps=1, batch_size=32)
    before = {name: tensor.detach().clone() for name, tensor in group.critic.params.items()}
    name, stacked = next(iter(group.critic.params.items()))
    with th.no_grad():
        next(iter(models[2].critic.parameters())).fill_(0.5)  # what a callback may do between two updates
    group.critic.copy_from_modules()
    assert th.equal(stacked[2], th.full_like(stacked[2], 0.5))
    assert th.equal(stacked[:2], before[name][:2])
    for other, tensor in group.critic.params.items():
        if other != name:
            assert th.equal(tensor, before[other])
