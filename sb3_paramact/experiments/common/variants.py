"""The actor variants the experiments compare: a policy, optionally with CAPS or the lock/unlock schedule.

``param`` and ``classic`` are the paper's pair (:data:`sb3_paramact.heads.options.HEAD_VARIANTS`); the others put
the head beside the field's answers: SB3's plain ``MlpPolicy``, CAPS smoothing (Mysore et al. 2021) on
each head, and the paper's future work, training that alternates between the trunk and the head.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from sb3_paramact.algorithms import ALGORITHMS
from sb3_paramact.heads.options import HEAD_VARIANTS
from sb3_paramact.zoo.settings import CAPS_ALGO_OF, parse_policy_kwargs

#: Fraction of the training budget that each phase of the ``*-lockstep`` variants lasts.
LOCKSTEP_PHASE_FRACTION = 0.1
LOCKSTEP_CALLBACK = "sb3_paramact.schedule.LockUnlockSchedule"  # the 0.2.0 name: run ids hash it


@dataclass(frozen=True)
class Variant:
    """An actor variant of ``compare``.

    :param policy: The policy name registered on the algorithm
    :param label: How reports and figures name it
    :param caps: Train with CAPS regularisation (the algorithm's ``caps_*`` form and its registry entry)
    :param lockstep: Alternate between training the trunk and the head (:class:`LockUnlockSchedule`),
        each phase :data:`LOCKSTEP_PHASE_FRACTION` of the budget
    """

    policy: str
    label: str
    caps: bool = False
    lockstep: bool = False

    def algo(self, algo: str) -> str:
        """The registry algorithm this variant trains with, for the command's ``--algo``.

        :raises ValueError: for a CAPS variant of an algorithm that has no CAPS form
        """
        if not self.caps or (ALGORITHMS.get(algo, None) is not None and ALGORITHMS[algo].caps):
            return algo
        if algo not in CAPS_ALGO_OF:
            raise ValueError(f"CAPS variants need --algo among {sorted(CAPS_ALGO_OF)}, got {algo!r}")
        return CAPS_ALGO_OF[algo]


VARIANTS: dict[str, Variant] = {
    "param": Variant(HEAD_VARIANTS["param"], "Learnable Tanh (param)"),
    "classic": Variant(HEAD_VARIANTS["classic"], "Classic Tanh"),
    "mlp": Variant("MlpPolicy", "SB3 MlpPolicy"),
    "param-caps": Variant(HEAD_VARIANTS["param"], "param + CAPS", caps=True),
    "classic-caps": Variant(HEAD_VARIANTS["classic"], "classic + CAPS", caps=True),
    "mlp-caps": Variant("MlpPolicy", "MlpPolicy + CAPS", caps=True),
    "param-lockstep": Variant(HEAD_VARIANTS["param"], "param, lock/unlock schedule", lockstep=True),
}
#: What ``compare`` runs when ``--variants`` is not given: the paper's pair.
DEFAULT_VARIANTS: tuple[str, ...] = ("param", "classic")
#: (variant, the variant it is measured against), in report order; a pair is reported when both ran.
COMPARISONS: tuple[tuple[str, str], ...] = (
    ("param", "classic"),
    ("param", "mlp"),
    ("param-caps", "classic"),
    ("classic-caps", "classic"),
    ("mlp-caps", "mlp"),
    ("param-caps", "classic-caps"),
    ("param-lockstep", "param"),
)

#: The head options a named variant may set, by the head of its base (:func:`head_family`): the policy's arguments.
HEAD_OPTIONS: dict[str, tuple[str, ...]] = {
    "param": ("k_range", "k_init", "branch_from", "squash", "weight_norm", "learned"),
    "classic": ("weight_norm",),
    "mlp": (),
}


def head_family(base: str) -> str:
    """The head of the built-in variant ``base``: ``"param"``, ``"classic"`` or ``"mlp"`` (SB3's own, no options)."""
    policy = VARIANTS[base].policy
    return next((name for name, head in HEAD_VARIANTS.items() if head == policy), "mlp")


@dataclass(frozen=True)
class NamedVariant:
    """A variant a user names (in a claims file): a built-in variant with head options and settings over its own.

    Its runs carry the base's name and the resolved settings, so that two names for the same settings share runs.

    :param base: A key of :data:`VARIANTS`
    :param head: Head options (:data:`HEAD_OPTIONS` of the base's head), put into ``policy_kwargs``
    :param settings: rl-zoo3 settings over every other source (the variant's level of ``resolve_settings``)
    :param label: How reports name it
    :param conf_entries: Env id (or ``default``) -> the entry of an rl-zoo3 ``--conf-file`` that replaces the
        registry's for this variant (empty: the registry's, or the command's ``--conf-file``)
    """

    base: str
    head: Mapping[str, Any] = field(default_factory=dict)
    settings: Mapping[str, Any] = field(default_factory=dict)
    label: str = ""
    conf_entries: Mapping[str, dict[str, Any]] = field(default_factory=dict)

    def conf_entry(self, env_id: str) -> dict[str, Any] | None:
        """The conf file's entry of ``env_id`` (else its ``default``), or None without a conf file."""
        return self.conf_entries.get(env_id, self.conf_entries.get("default"))

    def with_head(self, settings: dict[str, Any]) -> dict[str, Any]:
        """``settings`` with the head options merged into their ``policy_kwargs``."""
        if not self.head:
            return settings
        kwargs = settings.get("policy_kwargs") or {}
        if isinstance(kwargs, str):
            kwargs = parse_policy_kwargs(kwargs)
        return {**settings, "policy_kwargs": {**kwargs, **self.head}}
