"""sb3-contrib's CrossQ with the stochastic parameterised squash and its classic baseline (the ``contrib`` extra)."""
