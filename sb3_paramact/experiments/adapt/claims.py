"""The contrast ``adapt`` declares before its seeds run: one primary measure, two arms, a direction and a size.

The same form as ``compare``'s reward claims: a measure, a direction, a size, its looks (a
:class:`~sb3_paramact.experiments.sequential.Design`), and ``declared`` and ``seen`` to say when it was fixed
and which seeds had run by then. A contrast is judged only on the run it was declared for: its env, its
actuator change and its recipe (:meth:`AdaptClaim.applies_to`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from sb3_paramact.experiments.adapt.adapt_config import FINE_TUNING_ARMS, AdaptConfig
from sb3_paramact.experiments.sequential import Design

#: Per-seed measures a contrast can rest on, with their names (:mod:`~sb3_paramact.experiments.adapt.analysis`).
MEASURES: dict[str, str] = {
    "recovery_fraction": "recovery, as a fraction of the reward lost (denominator floored)",
    "recovery": "reward recovered (reward at the last step minus right after the change)",
}
#: The level of the adaptation verdict: one declared contrast, so the whole family-wise level.
LEVEL = 0.05


@dataclass(frozen=True)
class AdaptClaim:
    """A claimed difference ``new - baseline`` of one per-seed measure of one fine-tuning arm, paired by seed.

    :param env_id: The environment
    :param response: The actuator change (``ActuatorResponseWrapper`` arguments, as ``config.json`` writes them)
    :param recipe: The configuration fields the contrast was declared for (``algo``, the adaptation budget and
        recipe, the test episodes): a run with other values is not judged by it
    :param arm: The fine-tuning arm both sides ran (a key of ``FINE_TUNING_ARMS``)
    :param new: The variant claimed better
    :param baseline: The variant it is compared with
    :param measure: The primary measure, a key of :data:`MEASURES`
    :param direction: +1 when the claim is that ``new`` scores higher, -1 lower
    :param size: The claimed size of the difference, positive, in the measure's units
    :param floor: The least reward lost that a fraction divides by, in reward units (``recovery_fraction``)
    :param source: Where the claim and its size come from
    :param first: Seeds per variant at the first look
    :param round: Seeds per variant added between looks
    :param max_seeds: Seeds per variant at the last look
    :param declared: When the contrast was declared and for which grid
    :param seen: Seeds per variant adapted with this recipe when it was declared
    :param sides: The spending convention of its looks (:data:`~sb3_paramact.experiments.sequential.SIDES`)
    :param paired: Whether its looks pair seed ``i`` of both variants: the same seed's models, the same episodes
    """

    env_id: str
    response: Mapping[str, Any]
    recipe: Mapping[str, Any]
    arm: str
    new: str
    baseline: str
    measure: str
    direction: int
    size: float
    source: str
    floor: float = 0.0
    first: int = 10
    round: int = 10
    max_seeds: int = 40
    declared: str = ""
    seen: int = 0
    sides: str = "two-sided"
    paired: bool = True

    def __post_init__(self) -> None:
        if self.measure not in MEASURES or self.arm not in FINE_TUNING_ARMS or self.direction not in (1, -1):
            raise ValueError(f"a contrast needs a measure of {list(MEASURES)}, an arm of {FINE_TUNING_ARMS}: {self}")
        if not self.size > 0 or self.seen < 0 or (self.measure == "recovery_fraction" and not self.floor > 0):
            raise ValueError(f"a contrast needs size > 0, seen >= 0 and (for a fraction) floor > 0: {self}")

    @property
    def pair(self) -> str:
        return f"{self.arm} {self.new} vs {self.baseline}"

    def design(self, level: float = LEVEL) -> Design:
        """The contrast's looks at two-sided ``level``."""
        return Design(self.first, self.round, self.max_seeds, level, self.sides, self.paired)

    def applies_to(self, config: AdaptConfig) -> bool:
        """Whether ``config`` is the run this contrast was declared for: env, change, recipe and both variants."""
        data = _plain(config.to_dict())
        same_recipe = all(data.get(key) == value for key, value in _plain(dict(self.recipe)).items())
        return (
            config.env == self.env_id
            and data["response"] == _plain(dict(self.response))
            and same_recipe
            and {self.new, self.baseline} <= set(config.variants)
        )


def _plain(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` as ``config.json`` holds it (lists, floats), so that a tuple and a list compare equal."""
    loaded: dict[str, Any] = json.loads(json.dumps(data, default=str))
    return loaded


CLAIMS: tuple[AdaptClaim, ...] = (
    AdaptClaim(
        env_id="LunarLanderContinuous-v3",
        response={"gain": [0.5, 1.0]},
        recipe={
            "algo": "ddpg",
            "adapt_steps": 5000,
            "adapt_learning_starts": 500,
            "adapt_learning_rate": 1e-4,
            "critic_warmup": 1500,
            "eval_episodes": 100,
            "fresh_test_episodes": True,
            "control": True,
        },
        arm="head_only",
        new="param",
        baseline="classic",
        measure="recovery_fraction",
        direction=+1,
        size=0.25,
        floor=50.0,
        source="issue 47: head-only fine-tuning of the param head recovers at least a quarter more of the lost "
        "reward than that of the classic head (the smallest difference worth a head); floor 50, a quarter of "
        "the 200 that solves the task",
        declared="2026-12-24 for `results/paper-lite` (preset paper-lite-40), before any seed ran with its recipe",
        seen=0,
    ),
)


def claim_for(config: AdaptConfig) -> AdaptClaim | None:
    """The declared contrast that ``config`` is the run of, if any."""
    return next((claim for claim in CLAIMS if claim.applies_to(config)), None)
