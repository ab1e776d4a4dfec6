"""``python -m sb3_paramact.experiments.adapt``: the same as ``sb3-paramact adapt``."""

import sys

from sb3_paramact.experiments.adapt.command import main

sys.exit(main())
