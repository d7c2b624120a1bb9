"""``python -m fovit.profile``: restart with ``OMP_WAIT_POLICY=PASSIVE``, then run the CLI.

OpenMP reads ``OMP_WAIT_POLICY`` once, when torch loads it, so the CLI restarts itself with the
policy set: spin-waiting threads (the default) make small workloads look up to 4x slower than they
are whenever anything else uses the CPU (see :func:`fovit.profile.timing.busy_cpu_warning`). A
policy the user set wins.
"""

import os
import sys

if __name__ == "__main__":
    if os.name == "posix" and "OMP_WAIT_POLICY" not in os.environ:
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
        os.execv(sys.executable, [sys.executable, "-m", "fovit.profile", *sys.argv[1:]])
    from fovit.profile.cli import main

    sys.exit(main())
