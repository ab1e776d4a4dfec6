"""sb3-contrib's TQC with the stochastic head actors (needs the ``contrib`` extra: sb3-contrib)."""
