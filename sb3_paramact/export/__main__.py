"""``python -m sb3_paramact.export``: the same as ``sb3-paramact export``."""

import sys

from sb3_paramact.export.command import main

sys.exit(main())
