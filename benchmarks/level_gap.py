"""The LunarLander level gap from the committed records: final model, best checkpoint and the paper's levels.

Reads only ``results/paper-lite/records`` (no training) and prints the tables of docs/evidence.md's
"The level gap" section:

    python benchmarks/level_gap.py
    python benchmarks/level_gap.py --out results/paper-lite --env LunarLanderContinuous-v3
"""

from sb3_paramact.experiments.level_gap import main

if __name__ == "__main__":
    main()
