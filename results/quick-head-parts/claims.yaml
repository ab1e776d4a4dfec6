# The head taken apart (issue #45): which branch of the parameterised head does what, on Pendulum at the quick preset.
# Declared 2026-12-24, before any run of the two one-branch heads. The size comes from results/quick-stacked: seeds
# 0-4 of param and classic at the same preset and engine. Those runs are bit for bit this grid's seeds 0-4 of
# param and classic, so claim 1 had seen 5 seeds per variant (seen: 5); claims 2 and 3 had seen none of their new head.
# One primary measure per pair (CAPS Sm, the paper's Pendulum claim); the report gives each head's reward beside it.
# Run: sb3-paramact compare --claims examples/claims/head-parts.yaml --engine stacked --until-decided
#      --out results/quick-head-parts
family_level: 0.05
variants:
  param-slope:
    base: param
    head: {learned: slope}
    label: "slope only (x0 = 0)"
  param-shift:
    base: param
    head: {learned: shift}
    label: "shift only (k = k_init)"
claims:
  # smoothness: CAPS Sm, lower is smoother; size 0.0025 = 20 % of classic's mean Sm (0.0127) at quick-stacked
  - {env: Pendulum-v1, new: param, baseline: classic, measure: seed_caps_sm, direction: lower, size: 0.0025,
     paired: true, first: 5, round: 5, max_seeds: 30, sd: 0.009, run_seconds: 90,
     source: "the paper's smoother actuation, at the quick preset; size 20 % of classic's Sm in results/quick-stacked",
     declared: "2026-12-24 on results/quick-head-parts, after results/quick-stacked's seeds 0-4", seen: 5}
  - {env: Pendulum-v1, new: param-slope, baseline: classic, measure: seed_caps_sm, direction: lower, size: 0.0025,
     paired: true, first: 5, round: 5, max_seeds: 30, sd: 0.009, run_seconds: 90,
     source: "the slope branch alone: does it keep the head's smoothness?",
     declared: "2026-12-24 on results/quick-head-parts", seen: 0}
  - {env: Pendulum-v1, new: param-shift, baseline: classic, measure: seed_caps_sm, direction: lower, size: 0.0025,
     paired: true, first: 5, round: 5, max_seeds: 30, sd: 0.009, run_seconds: 90,
     source: "the shift branch alone: does it keep the head's smoothness?",
     declared: "2026-12-24 on results/quick-head-parts", seen: 0}
