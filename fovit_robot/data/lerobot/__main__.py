"""``python -m fovit_robot.data.lerobot``: see :mod:`fovit_robot.data.lerobot.cli`."""

import sys

from fovit_robot.data.lerobot.cli import main

sys.exit(main())
