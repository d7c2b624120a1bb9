"""``python -m fovit.mae``."""

import sys

from fovit.mae.cli import main

sys.exit(main())
