# The paper's claims (Hossny et al.), as `compare` judges them when no --claims file is given.
# The format: docs/claims.md. Each claim's measure, size and looks were fixed before the seeds its verdict
# rests on; `declared` and `seen` say when, and which seeds had run by then.
family_level: 0.05
claims:
  - env: LunarLanderContinuous-v3
    new: param
    baseline: classic
    measure: seed_scores
    direction: higher
    size: 26.44  # 140.69 - 114.25
    paired: false
    first: 5
    round: 5
    max_seeds: 40  # issue #28: up to 40 seeds per variant
    source: "Hossny et al., Table 1: 140.69 (param) vs 114.25 (classic) mean episode reward"
    declared: "2026-12-17 (the maximum of 40 the same day) on `results/paper-lite`"
    seen: 5  # seeds 0-4 of both heads were committed on 2026-12-14
  - env: BipedalWalker-v3
    new: param
    baseline: classic
    measure: seed_scores
    direction: higher
    size: 42.33  # 167.60 - 125.27
    paired: false
    first: 5
    round: 5
    max_seeds: 5  # issue #28: about an hour a run here; one look at the 5 committed seeds
    source: "Hossny et al., Table 1: 167.60 (param) vs 125.27 (classic) mean episode reward"
    declared: "2026-12-17 on `results/paper-lite`"
    seen: 5  # seeds 0-4 of both heads were committed on 2026-12-14/15
  - env: Pendulum-v1
    new: param
    baseline: classic
    measure: seed_caps_sm
    direction: lower
    size: 0.0026
    paired: false
    first: 5
    round: 5
    max_seeds: 30
    source: "Hossny et al.'s smoother actuation; measure and size declared in results/paper-pendulum-caps/DECLARED.md"
    declared: "2026-12-17 on `results/paper-pendulum-caps`, sized from classic's Sm at its first 5 seeds"
    seen: 5  # seeds 0-4 of all four variants were committed on 2026-12-14
