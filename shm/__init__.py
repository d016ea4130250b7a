"""shm — structural health monitoring with cross-model cross-mode (CMCM) model updating.

shm solves many small dense problems (30–1000 unknowns), for which multi-threaded BLAS costs far
more in thread hand-off than it gains: on a loaded 2-core machine one 20×20 triangular solve took
2 ms with threads and 0.03 ms without. Unless the caller chose otherwise (or numpy is already
imported), BLAS runs single-threaded.
"""

import os
import sys

if "numpy" not in sys.modules:
    for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")

from shm.errors import ShmError

__version__ = "0.1.0"
__all__ = ["ShmError", "__version__"]
