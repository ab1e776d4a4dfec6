"""``python -m sb3_paramact.zoo train|enjoy ...``: the same as ``sb3-paramact zoo``."""

import sys

from sb3_paramact.zoo.command import main

sys.exit(main())
