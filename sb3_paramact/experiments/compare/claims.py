"""The claims the comparison tests: one primary measure, a direction and a size per env and pair, declared here.

The report's verdicts and ``compare --until-decided`` both read this table, and nothing else. A claim's
measure, size and looks are fixed before the seeds its verdict rests on; ``declared`` and ``seen`` say when,
and which seeds had run by then.
"""

from __future__ import annotations

from dataclasses import dataclass

from sb3_paramact.experiments.sequential import Design

#: Per-seed measures a claim can rest on (keys of the report's per-variant summary), with their names.
MEASURES: dict[str, str] = {
    "seed_scores": "test reward",
    "seed_caps_sm": "CAPS smoothness Sm",
    "seed_mean_abs_delta": "mean abs action change per step",
}
#: The family-wise level of a report's verdicts: split equally over its claims (Bonferroni).
FAMILY_LEVEL = 0.05


@dataclass(frozen=True)
class Claim:
    """A claimed difference ``new - baseline`` of one per-seed measure on one env, and its looks.

    :param env_id: The environment
    :param new: The variant claimed better
    :param baseline: The variant it is compared with
    :param measure: The primary measure, a key of :data:`MEASURES` (one score per training seed)
    :param direction: +1 when the claim is that ``new`` scores higher, -1 lower
    :param size: The claimed size of the difference, positive, in the measure's units
    :param source: Where the claim and its size come from
    :param first: Seeds per variant at the first look
    :param round: Seeds per variant added between looks
    :param max_seeds: Seeds per variant at the last look
    :param declared: When the claim was declared and on which grid
    :param seen: Seeds per variant of that grid that had run when it was declared (seeds ``0`` to ``seen - 1``)
    :param sides: The spending convention of its looks (:data:`~sb3_paramact.experiments.sequential.SIDES`)
    :param paired: Whether its looks pair seed ``i`` of both variants (paired t intervals), declared with it
    """

    env_id: str
    new: str
    baseline: str
    measure: str
    direction: int
    size: float
    source: str
    first: int = 5
    round: int = 5
    max_seeds: int = 30
    declared: str = ""
    seen: int = 0
    sides: str = "two-sided"
    paired: bool = False

    def __post_init__(self) -> None:
        if self.measure not in MEASURES or self.direction not in (1, -1) or not self.size > 0 or self.seen < 0:
            raise ValueError(
                f"a claim needs a measure of {list(MEASURES)}, direction +1 or -1, size > 0, seen >= 0: {self}"
            )

    @property
    def pair(self) -> str:
        return f"{self.new} vs {self.baseline}"

    @property
    def claimed_difference(self) -> float:
        """The claimed ``new - baseline``, signed."""
        return self.direction * self.size

    def design(self, level: float) -> Design:
        """The claim's looks at two-sided ``level`` (its share of the family's)."""
        return Design(self.first, self.round, self.max_seeds, level, self.sides, self.paired)


CLAIMS: tuple[Claim, ...] = (
    Claim(
        "LunarLanderContinuous-v3",
        "param",
        "classic",
        "seed_scores",
        +1,
        round(140.69 - 114.25, 2),
        "Hossny et al., Table 1: 140.69 (param) vs 114.25 (classic) mean episode reward",
        max_seeds=40,  # issue #28: up to 40 seeds per variant
        declared="2026-12-17 (the maximum of 40 the same day) on `results/paper-lite`",
        seen=5,  # seeds 0-4 of both heads were committed on 2026-12-14
    ),
    Claim(
        "BipedalWalker-v3",
        "param",
        "classic",
        "seed_scores",
        +1,
        round(167.60 - 125.27, 2),
        "Hossny et al., Table 1: 167.60 (param) vs 125.27 (classic) mean episode reward",
        max_seeds=5,  # issue #28: about an hour a run here; one look at the 5 committed seeds
        declared="2026-12-17 on `results/paper-lite`",
        seen=5,  # seeds 0-4 of both heads were committed on 2026-12-14/15
    ),
    Claim(
        "Pendulum-v1",
        "param",
        "classic",
        "seed_caps_sm",
        -1,
        0.0026,
        "Hossny et al.'s smoother actuation; measure and size declared in results/paper-pendulum-caps/DECLARED.md",
        declared="2026-12-17 on `results/paper-pendulum-caps`, sized from classic's Sm at its first 5 seeds",
        seen=5,  # seeds 0-4 of all four variants were committed on 2026-12-14
    ),
)


def claim_for(env_id: str, new: str, baseline: str) -> Claim | None:
    """The declared claim of ``new`` against ``baseline`` on ``env_id``, if any."""
    return next((c for c in CLAIMS if (c.env_id, c.new, c.baseline) == (env_id, new, baseline)), None)
