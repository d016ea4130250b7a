"""shm — structural health monitoring with cross-model cross-mode (CMCM) model updating.

shm solves many small dense problems (30–1000 unknowns), for which multi-threaded BLAS costs far
more in thread hand-off than it gains: on a loaded 2-core machine one joint-expansion evaluation
of the paper beam took 10.8 ms with BLAS threads and 0.27 ms without. So BLAS runs with
``SHM_BLAS_THREADS`` threads (default 1): through the environment when numpy is not loaded yet,
through threadpoolctl when it is.
"""

import os
import sys

_THREADS = os.environ.get("SHM_BLAS_THREADS", "1")
if "numpy" not in sys.modules:
    for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, _THREADS)
else:
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=int(_THREADS), user_api="blas")

from shm.errors import ShmError  # noqa: E402  (after the BLAS set-up above)

__version__ = "0.1.0"
__all__ = ["ShmError", "__version__"]
