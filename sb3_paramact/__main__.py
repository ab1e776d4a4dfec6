"""``python -m sb3_paramact <command> ...``: the same as ``sb3-paramact <command> ...``."""

import sys

from sb3_paramact.cli import main

sys.exit(main())
