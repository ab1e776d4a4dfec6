"""Sequential seeding: a grid's declared claims decide how many seeds their pairs get, a round at a time.

Everything is read from the finished records, so a new invocation resumes where the last stopped: it counts
the seeds each claim's pair has finished, makes the looks they reach, and asks for the next round of seeds
only for the claims still undecided below their maximum.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_paramact.experiments.common.presets import Preset
from sb3_paramact.experiments.common.records import RunStore
from sb3_paramact.experiments.compare.claims import Claim, ClaimSet, paper_claims
from sb3_paramact.experiments.compare.grid import build_grid
from sb3_paramact.experiments.compare.spec import RunSpec
from sb3_paramact.experiments.sequential import Design, Look, finished, looks_of

#: The episode field each claim measure averages per seed.
EPISODE_FIELD = {"seed_scores": "reward", "seed_caps_sm": "caps_sm", "seed_mean_abs_delta": "mean_abs_delta"}


def grid_claims(preset: Preset, variants: tuple[str, ...], claims: ClaimSet | None = None) -> list[Claim]:
    """The declared claims (default: the shipped ones) whose env and both variants are in the grid."""
    claims = claims or paper_claims()
    return [
        claim
        for env in preset.envs
        for new in variants
        for base in variants
        if (claim := claims.claim_for(env, new, base)) is not None
    ]


def claim_seeds(preset: Preset, claim: Claim) -> tuple[int, ...]:
    """A claim pair's seeds in look order: the preset's, then the next integers, up to the claim's maximum."""
    seeds = list(preset.seeds)[: claim.max_seeds]
    following = max(seeds, default=-1) + 1
    while len(seeds) < claim.max_seeds:
        seeds.append(following)
        following += 1
    return tuple(seeds)


@dataclass
class ClaimState:
    """Where one claim stands: its pair's runs in seed order, the seeds both variants have finished, its looks."""

    claim: Claim
    design: Design
    specs: dict[str, list[RunSpec]]
    done: int
    looks: list[Look]

    @property
    def decided(self) -> bool:
        """Whether the claim needs no more seeds: decided, or at its maximum."""
        return finished(self.design, self.looks) or self.done >= self.claim.max_seeds

    def next_round(self) -> list[RunSpec]:
        """The runs of the next look's seeds that are not finished (none when the claim needs no more)."""
        if self.decided:
            return []
        made = self.looks[-1].n if self.looks else 0
        target = next(n for n in self.design.looks if n > made)
        return [spec for variant in (self.claim.new, self.claim.baseline) for spec in self.specs[variant][:target]]


def claim_states(
    preset: Preset,
    variants: tuple[str, ...],
    overrides: dict[str, Any],
    store: RunStore,
    claim_set: ClaimSet | None = None,
) -> list[ClaimState]:
    """Every claim of the grid with its looks from the finished records (at the report's family level).

    :param claim_set: The grid's claims and the variants they name (default: the shipped claims)
    """
    claim_set = claim_set or paper_claims()
    claims = grid_claims(preset, variants, claim_set)
    states = []
    for claim in claims:
        extended = preset.with_changes(envs=(claim.env_id,), seeds=claim_seeds(preset, claim))
        specs: dict[str, list[RunSpec]] = {}
        for spec in build_grid(extended, (claim.new, claim.baseline), overrides, named=claim_set.variants):
            specs.setdefault(spec.reported_as, []).append(spec)
        scores: dict[str, list[float]] = {}
        for variant, runs in specs.items():
            scores[variant] = []
            for spec in runs:  # in seed order; a gap ends what the looks can use
                if not store.is_done(spec.run_id):
                    break
                episodes = store.load(spec.run_id)["episodes"]
                scores[variant].append(float(np.mean([e[EPISODE_FIELD[claim.measure]] for e in episodes])))
        design = claim.design(claim_set.family_level / len(claims))
        looks = looks_of(design, claim.direction, claim.size, scores[claim.new], scores[claim.baseline])
        done = min(len(scores[claim.new]), len(scores[claim.baseline]))
        states.append(ClaimState(claim, design, specs, done, looks))
    return states


def finished_extra_specs(states: list[ClaimState], store: RunStore, specs: list[RunSpec]) -> list[RunSpec]:
    """The claims' finished runs that ``specs`` (the preset's grid) does not already hold, for the report."""
    known = {(spec.run_id, spec.reported_as) for spec in specs}  # a run can stand for two names of its settings
    extra = []
    for state in states:
        for runs in state.specs.values():
            for spec in runs:
                if (spec.run_id, spec.reported_as) not in known and store.is_done(spec.run_id):
                    extra.append(spec)
                    known.add((spec.run_id, spec.reported_as))
    return extra


def state_line(state: ClaimState) -> str:
    """One line of where a claim stands, for the command's output."""
    claim = state.claim
    look = state.looks[-1] if state.looks else None
    where = f"look at {look.n} seeds per variant: {look.verdict}" if look else "no look yet"
    more = "" if state.decided else "; next round of seeds to run"
    return f"{claim.env_id} {claim.pair} ({claim.measure}): {state.done} seeds finished, {where}{more}"
