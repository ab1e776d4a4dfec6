"""A variant's per-seed measures as a compare summary holds them, drawn for the verdict tests."""

from __future__ import annotations

from typing import Any

import numpy as np


def variant_measures(rewards: np.ndarray, rng: np.random.Generator) -> dict[str, Any]:
    """``rewards`` as the seeds' scores, with smoothness measures drawn around typical values."""
    return {
        "seed_scores": list(rewards),
        "seed_caps_sm": list(rng.normal(0.02, 0.004, rewards.size)),
        "seed_mean_abs_delta": list(rng.normal(0.4, 0.1, rewards.size)),
    }
