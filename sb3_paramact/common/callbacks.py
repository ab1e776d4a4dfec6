"""TensorBoard inspection of the parameterised head while training: learned ``k``/``x0``, curves, smoothness."""

from __future__ import annotations

import dataclasses
import logging
import warnings
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Image, TensorBoardOutputFormat
from stable_baselines3.common.vec_env import VecEnv

from sb3_paramact.common.extras import import_extra
from sb3_paramact.common.sb3_compat import stdout_key, stdout_key_length, wrap_env
from sb3_paramact.common.smoothness import caps_smoothness, mean_abs_delta
from sb3_paramact.heads.layers import SQUASH_FUNCTIONS
from sb3_paramact.heads.policy import has_param_head

PREFIX = "paramact"
SMOOTHNESS_TAGS: tuple[str, ...] = (f"{PREFIX}/smoothness/caps_sm", f"{PREFIX}/smoothness/mean_abs_delta")
CURVES_TAG = f"{PREFIX}/curves"
# States drawn per panel of the curves figure (evenly spaced along the episode): enough to show the
# drift from start to end, few enough to keep the figure cheap to draw.
N_CURVE_STATES = 24

_LOGGER = logging.getLogger(__name__)
#: The policy classes :func:`_report_no_head` has logged in this process.
_REPORTED_NO_HEAD: set[type] = set()


def _check_positive_int(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def _report_no_head(model: Any, actor: object) -> None:
    """Log at INFO, once per process and policy class, that a model without a parameterised head gets no k/x0 tags.

    Not a warning: ``ClassicTanhPolicy`` and ``MlpPolicy`` are supported, and compare trains many of them per process.
    """
    policy_class = type(model.policy)
    if policy_class in _REPORTED_NO_HEAD:
        return
    _REPORTED_NO_HEAD.add(policy_class)
    aliases = [
        name for name, cls in model.policy_aliases.items() if cls is policy_class and name != policy_class.__name__
    ]
    policy_name = policy_class.__name__ + (f" ({', '.join(aliases)})" if aliases else "")
    _LOGGER.info(
        "ParamActivationCallback: policy %s (actor %s) has no parameterised activation head; only the %s/smoothness/ "
        "tags are recorded",
        policy_name,
        type(actor).__name__,
        PREFIX,
    )


def scalar_tags(names: Sequence[str]) -> list[str]:
    """The per-actuator scalar tags written for actuators ``names``, in order.

    :param names: Actuator names
    :return: ``paramact/{k_mean,k_std,x0_mean,x0_std}/<name>`` for each name
    """
    return [f"{PREFIX}/{stat}/{name}" for name in names for stat in ("k_mean", "k_std", "x0_mean", "x0_std")]


def _check_actuator_names(actuator_names: Any) -> list[str] | None:
    """Validate ``actuator_names`` (length is checked against the model later)."""
    if actuator_names is None:
        return None
    if isinstance(actuator_names, str) or not isinstance(actuator_names, Sequence):
        raise TypeError(f"actuator_names must be a list of strings or None, got {actuator_names!r}")
    names = list(actuator_names)
    if not all(isinstance(name, str) and name.strip() for name in names):
        raise TypeError(f"actuator_names must be non-empty strings, got {names!r}")
    if len(set(names)) != len(names):
        raise ValueError(f"actuator_names must be unique, got {names!r}")
    # SB3's stdout table truncates keys (after the ``paramact/`` group) and raises on a collision.
    shown = [stdout_key("   " + tag[len(PREFIX) + 1 :]) for tag in scalar_tags(names)]
    if len(set(shown)) != len(shown):
        raise ValueError(
            f"actuator_names {names!r} collide once truncated to SB3's {stdout_key_length()}-character "
            "stdout keys; use shorter names"
        )
    return names


class ParamActivationCallback(BaseCallback):
    """Make the learned activation of a :class:`~sb3_paramact.td3.policies.ParamTanhActor` visible in TensorBoard.

    Every ``log_freq`` environment steps it evaluates ``actor.activation_parameters`` on the most recent
    ``batch_size`` observations of the replay buffer (preprocessed as SB3 does for training) and records,
    per actuator ``<name>``: scalars ``paramact/k_mean/<name>``, ``paramact/k_std/<name>``,
    ``paramact/x0_mean/<name>``, ``paramact/x0_std/<name>`` and histograms ``paramact/k/<name>``,
    ``paramact/x0/<name>``.

    Every ``figure_freq`` steps it runs one episode (at most ``max_episode_steps`` steps, reset with
    ``episode_seed``) of the current deterministic policy on a separate environment and records the
    action smoothness of that episode, ``paramact/smoothness/caps_sm`` and
    ``paramact/smoothness/mean_abs_delta`` (of the actions scaled to [-1, 1]), and the image
    ``paramact/curves``: per actuator, the learned curves ``tanh(k (x - x0))`` (``2 sigmoid(.) - 1`` for
    ``squash="sigmoid"``) at states along the episode, bright at the start and dark at the end, with
    ``tanh(x)`` (dashed) and the curves of the ``k_range`` bounds at ``x0 = 0`` (dotted) for reference.

    TensorBoard receives every value at the step it was computed (written directly, so SB3's own
    records and dumps are untouched); stdout/csv/json get the scalars with SB3's next dump (the latest
    value). Models whose actor has no parameterised head (``ClassicTanhPolicy``, ``MlpPolicy``) get the
    smoothness tags only (said once per process at ``logging.INFO``).

    Its cost is under 1 % of the ``learn()`` time with the defaults: ``benchmarks/callback_overhead.py``
    measures it, and ``docs/tensorboard.md`` gives the figures.

    :param log_freq: Environment steps between two records of the ``k``/``x0`` statistics
    :param figure_freq: Environment steps between two smoothness episodes (and curve figures)
    :param actuator_names: One name per action dimension for the tags; ``a0``, ``a1``, ... by default
    :param batch_size: Number of recent replay-buffer observations to evaluate ``k`` and ``x0`` on
    :param eval_env: Environment for the smoothness episode (a single env or a one-env ``VecEnv``, giving
        raw observations: the model's ``VecNormalize`` statistics, if any, are applied); by default one
        is made from the training env's spec
    :param max_episode_steps: Cap on the length of the smoothness episode
    :param episode_seed: Seed of every smoothness episode's reset (the same start state each time), or None
    :param verbose: Verbosity level: 0 silent, 1 prints the smoothness of each episode
    """

    def __init__(
        self,
        log_freq: int = 1000,
        figure_freq: int = 10000,
        actuator_names: list[str] | None = None,
        batch_size: int = 256,
        eval_env: gym.Env | VecEnv | None = None,
        max_episode_steps: int = 500,
        episode_seed: int | None = 0,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose=verbose)
        self.log_freq = _check_positive_int("log_freq", log_freq)
        self.figure_freq = _check_positive_int("figure_freq", figure_freq)
        self.actuator_names = _check_actuator_names(actuator_names)
        self.batch_size = _check_positive_int("batch_size", batch_size)
        self.max_episode_steps = _check_positive_int("max_episode_steps", max_episode_steps)
        if episode_seed is not None and (isinstance(episode_seed, bool) or not isinstance(episode_seed, int)):
            raise TypeError(f"episode_seed must be an int or None, got {episode_seed!r}")
        self.episode_seed = episode_seed
        if eval_env is not None and not isinstance(eval_env, (gym.Env, VecEnv)):
            raise TypeError(f"eval_env must be a gymnasium.Env, a VecEnv or None, got {eval_env!r}")
        self._user_eval_env = eval_env
        self._eval_env: VecEnv | None = None
        self._eval_env_unusable = False
        self._has_head = False
        self._names: list[str] = []
        self._next_log = 0
        self._next_figure = 0

    # -- setup ---------------------------------------------------------------------------------------

    def _init_callback(self) -> None:
        action_space = self.model.action_space
        if not isinstance(action_space, spaces.Box):
            raise TypeError(f"ParamActivationCallback needs a Box action space, got {action_space!r}")
        n_actuators = int(np.prod(action_space.shape))
        if self.actuator_names is not None and len(self.actuator_names) != n_actuators:
            raise ValueError(
                f"actuator_names has {len(self.actuator_names)} names but the action space has {n_actuators} "
                f"dimensions: {self.actuator_names!r}"
            )
        self._names = self.actuator_names or [f"a{i}" for i in range(n_actuators)]
        actor = getattr(self.model, "actor", None)
        self._has_head = has_param_head(actor)
        if not self._has_head:
            _report_no_head(self.model, actor)

    def _on_training_start(self) -> None:
        # The next record is at the next multiple of each frequency, also after an earlier learn() call.
        self._next_log = (self.num_timesteps // self.log_freq + 1) * self.log_freq
        self._next_figure = (self.num_timesteps // self.figure_freq + 1) * self.figure_freq
        if self._has_head and self._tensorboard_formats():  # the curves figure: matplotlib, asked for now, not later
            import_extra("matplotlib.backends.backend_agg", "tensorboard", "ParamActivationCallback's curves figure")

    def _on_training_end(self) -> None:
        if self._eval_env is not None and self._user_eval_env is None:
            self._eval_env.close()
        self._eval_env = None

    # -- schedule ------------------------------------------------------------------------------------

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next_log:
            self._next_log = (self.num_timesteps // self.log_freq + 1) * self.log_freq
            if self._has_head:
                self._log_parameters()
        if self.num_timesteps >= self._next_figure:
            self._next_figure = (self.num_timesteps // self.figure_freq + 1) * self.figure_freq
            self._log_episode()
        return True

    # -- writing -------------------------------------------------------------------------------------

    def _actor(self) -> Any:
        return getattr(self.model, "actor", None)

    def _tensorboard_formats(self) -> list[TensorBoardOutputFormat]:
        return [fmt for fmt in self.logger.output_formats if isinstance(fmt, TensorBoardOutputFormat)]

    def _write(self, scalars: dict[str, float], others: dict[str, Any]) -> None:
        """Write to TensorBoard at the current step; hand the scalars to SB3's logger for the other formats."""
        for key, value in scalars.items():
            self.logger.record(key, value, exclude="tensorboard")
        tensorboard = self._tensorboard_formats()
        if not tensorboard:
            return
        values: dict[str, Any] = {**scalars, **others}
        excluded: dict[str, tuple[str, ...] | None] = dict.fromkeys(values)
        for fmt in tensorboard:
            fmt.write(values, excluded, step=self.num_timesteps)  # type: ignore[arg-type]

    # -- k and x0 on recent observations -------------------------------------------------------------

    def _recent_observations(self) -> Any:
        """The last ``batch_size`` observations of the replay buffer as tensors, or None if it is empty."""
        buffer = getattr(self.model, "replay_buffer", None)
        if not isinstance(buffer, BaseBuffer) or buffer.size() == 0:
            return None
        n_rows = min(buffer.size(), -(-self.batch_size // buffer.n_envs))
        rows = (buffer.pos - 1 - np.arange(n_rows)) % buffer.buffer_size
        stored = buffer.observations  # type: ignore[attr-defined]

        def take(array: np.ndarray) -> np.ndarray:
            return array[rows].reshape(-1, *array.shape[2:])[: self.batch_size]

        obs = {key: take(value) for key, value in stored.items()} if isinstance(stored, dict) else take(stored)
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None:
            obs = vec_normalize.normalize_obs(obs)
        if isinstance(obs, dict):
            return {key: buffer.to_torch(value) for key, value in obs.items()}
        return buffer.to_torch(obs)

    def _log_parameters(self) -> None:
        obs = self._recent_observations()
        if obs is None:
            return
        with th.no_grad():
            k, x0 = self._actor().activation_parameters(obs)
        k_np, x0_np = k.cpu().numpy(), x0.cpu().numpy()
        scalars: dict[str, float] = {}
        histograms: dict[str, np.ndarray] = {}
        for i, name in enumerate(self._names):
            for label, values in (("k", k_np[:, i]), ("x0", x0_np[:, i])):
                scalars[f"{PREFIX}/{label}_mean/{name}"] = float(values.mean())
                scalars[f"{PREFIX}/{label}_std/{name}"] = float(values.std())
                histograms[f"{PREFIX}/{label}/{name}"] = values
        self._write(scalars, histograms)

    # -- one episode: smoothness and curves ----------------------------------------------------------

    def _get_eval_env(self) -> VecEnv | None:
        if self._eval_env is not None or self._eval_env_unusable:
            return self._eval_env
        env: gym.Env | VecEnv | None = self._user_eval_env
        if env is None:
            spec = self.training_env.get_attr("spec", indices=[0])[0]
            if spec is None:
                self._give_up_eval_env("the training env has no spec; pass eval_env")
                return None
            # Wrappers that gymnasium cannot recreate (SB3's Monitor among them) are left out; the
            # observation-space check below catches one that mattered.
            wrappers = tuple(w for w in spec.additional_wrappers if w.kwargs is not None)
            try:
                env = gym.make(dataclasses.replace(spec, additional_wrappers=wrappers))
            except Exception as error:  # a diagnostic must not end the training run
                self._give_up_eval_env(f"gymnasium.make({spec.id!r}) failed ({error!r}); pass eval_env")
                return None
        vec_env = wrap_env(env)
        if vec_env.num_envs != 1:
            raise ValueError(f"eval_env must hold a single environment, got {vec_env.num_envs}")
        if vec_env.observation_space != self.model.observation_space:
            self._give_up_eval_env(
                f"its observation space {vec_env.observation_space} differs from the model's "
                f"{self.model.observation_space} (wrappers outside the env spec?); pass eval_env"
            )
            if self._user_eval_env is None:
                vec_env.close()
            return None
        self._eval_env = vec_env
        return vec_env

    def _give_up_eval_env(self, reason: str) -> None:
        self._eval_env_unusable = True
        warnings.warn(f"ParamActivationCallback: no smoothness episode, {reason}", UserWarning, stacklevel=2)

    def _run_episode(self, env: VecEnv) -> tuple[list[Any], np.ndarray]:
        """Run the deterministic policy for one episode; return the model-side observations and scaled actions."""
        vec_normalize = self.model.get_vec_normalize_env()
        env.seed(self.episode_seed)
        obs: Any = env.reset()
        observations: list[Any] = []
        actions: list[np.ndarray] = []
        for _ in range(self.max_episode_steps):
            model_obs = vec_normalize.normalize_obs(obs) if vec_normalize is not None else obs
            action, _ = self.model.predict(model_obs, deterministic=True)  # type: ignore[arg-type]
            observations.append(model_obs)
            actions.append(self.model.policy.scale_action(action)[0])
            obs, _, dones, _ = env.step(action)
            if dones[0]:
                break
        return observations, np.asarray(actions, dtype=np.float64).reshape(len(actions), -1)

    def _log_episode(self) -> None:
        env = self._get_eval_env()
        if env is None:
            return
        observations, actions = self._run_episode(env)
        if len(actions) < 2:
            return
        scalars = {
            SMOOTHNESS_TAGS[0]: caps_smoothness(actions),
            SMOOTHNESS_TAGS[1]: mean_abs_delta(actions),
        }
        if self.verbose >= 1:
            print(
                f"ParamActivationCallback step {self.num_timesteps}: caps_sm={scalars[SMOOTHNESS_TAGS[0]]:.4f} "
                f"mean_abs_delta={scalars[SMOOTHNESS_TAGS[1]]:.4f} over {len(actions)} steps"
            )
        others: dict[str, Any] = {}
        if self._has_head and self._tensorboard_formats():
            others[CURVES_TAG] = Image(self._curves_image(observations), "HWC")
        self._write(scalars, others)

    def _curves_image(self, observations: list[Any]) -> np.ndarray:
        """Draw the learned curves at up to ``N_CURVE_STATES`` states of the episode; return an RGB array."""
        picks = np.unique(np.linspace(0, len(observations) - 1, N_CURVE_STATES).round().astype(int))
        chosen = [observations[i] for i in picks]
        if isinstance(chosen[0], dict):
            batch: Any = {key: np.concatenate([obs[key] for obs in chosen]) for key in chosen[0]}
        else:
            batch = np.concatenate(chosen)
        actor = self._actor()
        obs_tensor, _ = self.model.policy.obs_to_tensor(batch)
        with th.no_grad():
            k, x0 = actor.activation_parameters(obs_tensor)
        squash = SQUASH_FUNCTIONS[getattr(actor, "squash", "tanh")]
        k_min, k_max = actor.k_range
        progress = picks / max(len(observations) - 1, 1)
        return _draw_curves(self._names, k.cpu(), x0.cpu(), progress, squash, (float(k_min), float(k_max)))


def _draw_curves(
    names: list[str],
    k: th.Tensor,
    x0: th.Tensor,
    progress: np.ndarray,
    squash: Any,
    k_range: tuple[float, float],
) -> np.ndarray:
    """The curves figure of :func:`~sb3_paramact.common.plotting.draw_activation_curves` as an RGB array."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure as MplFigure

    from sb3_paramact.common.plotting import draw_activation_curves

    n_cols = min(len(names), 4)
    n_rows = -(-len(names) // n_cols)
    fig = MplFigure(figsize=(max(3.2, 2.6 * n_cols), 0.3 + 2.2 * n_rows), dpi=72, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    draw_activation_curves(fig, names, k, x0, progress, squash, k_range)
    fig.suptitle("learned activation: bright = episode start, dark = end", fontsize=8)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
