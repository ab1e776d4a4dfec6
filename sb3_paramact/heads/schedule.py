"""Scheduled lock/unlock training: alternate between training the actor's trunk and its action head."""

from __future__ import annotations

from typing import Literal

from stable_baselines3.common.callbacks import BaseCallback

from sb3_paramact.heads.freezing import freeze_head, freeze_trunk, frozen_part

Part = Literal["trunk", "head"]
PARTS: tuple[str, ...] = ("trunk", "head")


def _check_steps(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer (a number of env steps), got {value!r}")
    return value


class LockUnlockSchedule(BaseCallback):
    """Alternate, in env steps, between training the trunk with the head frozen and the head with the trunk frozen.

    The env steps are counted by ``model.num_timesteps`` (those before ``learning_starts`` included). With
    ``start_with="trunk"``, the gradient steps that follow env steps ``1..trunk_steps`` train the trunk (and
    its features extractor) with the head frozen (:func:`~sb3_paramact.heads.freezing.freeze_head`), those after
    steps ``trunk_steps + 1..trunk_steps + head_steps`` train the head with the trunk frozen
    (:func:`~sb3_paramact.heads.freezing.freeze_trunk`), and so on; ``start_with="head"`` swaps the order. The
    critic always trains. The frozen part's optimizer state waits for its next phase.

    The phase is a function of ``model.num_timesteps`` only, so a saved model (the file does not record what
    is frozen) resumes in its phase when it is loaded and trained on with the same schedule and
    ``learn(..., reset_num_timesteps=False)``. When training ends the current phase stays in effect.

    Works with every model that :mod:`sb3_paramact.heads.freezing` supports (TD3 and DDPG with a ParamTanh or
    ClassicTanh policy). In an rl-zoo3 YAML::

        callback:
          - sb3_paramact.heads.schedule.LockUnlockSchedule: {trunk_steps: 5000, head_steps: 5000}

    :param trunk_steps: Env steps of each phase that trains the trunk (head frozen)
    :param head_steps: Env steps of each phase that trains the head (trunk frozen)
    :param start_with: The part trained first, ``"trunk"`` or ``"head"``
    :param sync_target: At each switch, set the target actor's newly frozen part to the actor's (by default
        the target keeps following the actor by Polyak averaging, as in plain training)
    :param freeze_shared_extractor: With ``share_features_extractor=True``, let the head phases freeze the
        features extractor the critic shares (see :func:`~sb3_paramact.heads.freezing.freeze_trunk`)
    :param verbose: 1 prints each switch
    """

    def __init__(
        self,
        trunk_steps: int,
        head_steps: int,
        start_with: Part = "trunk",
        sync_target: bool = False,
        freeze_shared_extractor: bool = False,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose)
        self.trunk_steps = _check_steps("trunk_steps", trunk_steps)
        self.head_steps = _check_steps("head_steps", head_steps)
        if start_with not in PARTS:
            raise ValueError(f"start_with must be one of {PARTS}, got {start_with!r}")
        self.start_with: Part = start_with
        self.sync_target = sync_target
        self.freeze_shared_extractor = freeze_shared_extractor
        self._training: Part | None = None  # the part this callback last set to train

    def trained_part(self, num_timesteps: int) -> Part:
        """The part that trains after env step ``num_timesteps`` (1-based; 0 counts as the first step).

        :param num_timesteps: Env steps taken (``model.num_timesteps``)
        """
        first, second = (
            (self.trunk_steps, self.head_steps) if self.start_with == "trunk" else (self.head_steps, self.trunk_steps)
        )
        position = (max(num_timesteps, 1) - 1) % (first + second)
        other: Part = "head" if self.start_with == "trunk" else "trunk"
        return self.start_with if position < first else other

    def _apply(self, num_timesteps: int) -> None:
        part = self.trained_part(num_timesteps)
        if part == self._training:
            return
        self._training = part
        frozen = "head" if part == "trunk" else "trunk"
        if frozen_part(self.model) == frozen:  # type: ignore[arg-type]
            return
        if frozen == "head":
            freeze_head(self.model, sync_target=self.sync_target)  # type: ignore[arg-type]
        else:
            freeze_trunk(
                self.model,  # type: ignore[arg-type]
                freeze_shared_extractor=self.freeze_shared_extractor,
                sync_target=self.sync_target,
            )
        if self.verbose >= 1:
            print(f"LockUnlockSchedule: from env step {num_timesteps}: training the {part}, the {frozen} frozen")

    def _on_training_start(self) -> None:
        # The model may have been loaded or unfrozen since: look at its flags again. The gradient steps
        # that come next follow env step num_timesteps + 1.
        self._training = None
        self._apply(self.model.num_timesteps + 1)

    def _on_step(self) -> bool:
        self._apply(self.num_timesteps)
        self.logger.record("paramact/lock_unlock_head_trains", int(self.trained_part(self.num_timesteps) == "head"))
        return True
