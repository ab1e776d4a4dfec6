"""``python -m sb3_paramact.experiments.compare``: the same as ``sb3-paramact compare``."""

import sys

from sb3_paramact.experiments.compare.command import main

sys.exit(main())
