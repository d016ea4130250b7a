"""``python -m shm``: the ``shm`` command line (:mod:`shm.cli`)."""

import sys

from shm.cli import main

sys.exit(main())
