"""shm — structural health monitoring with cross-model cross-mode (CMCM) model updating.

The public Python API, importable from here (``from shm import load_model, prepare, update``);
each name is loaded from its package on first use, so ``import shm`` stays cheap:

- models and modes (:mod:`shm.engine`): :func:`load_model`, :func:`model_from_dict`,
  :func:`model_modes`, :func:`complex_modes`, :func:`mac`, :func:`mpc`;
- the update (:mod:`shm.engine.update`): :func:`prepare`, :func:`update`,
  :class:`Measurement`, :class:`Noise`, :class:`UpdateResult` (coefficients with their std);
- estimates (:mod:`shm.estimates`, the ``shm.modal/1`` format): :func:`read_estimate`,
  :func:`parse_estimate`, :func:`write_estimate`, :func:`make_estimate`, :class:`ModalEstimate`;
- identification (:mod:`shm.identify`): :func:`read_recording`, :func:`write_recording`,
  :class:`Recording`, :func:`identify`, :func:`merge_setups`;
- diagnosis (:mod:`shm.diagnosis`): :func:`diagnose`, :class:`Diagnosis`,
  :func:`learn_temperature`.

shm solves many small dense problems (30–1000 unknowns), for which multi-threaded BLAS costs far
more in thread hand-off than it gains: on a loaded 2-core machine one joint-expansion evaluation
of the paper beam took 10.8 ms with BLAS threads and 0.27 ms without. So BLAS runs with
``SHM_BLAS_THREADS`` threads (default 1): through the environment for every BLAS loaded after
``import shm`` (numpy's, and scipy's own, loaded with scipy.linalg), through threadpoolctl for
those loaded before.
"""

import importlib
import os
import sys

_THREADS = os.environ.get("SHM_BLAS_THREADS", "1")
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, _THREADS)  # BLAS libraries loaded from now on (scipy's own)
if "numpy" in sys.modules:  # and those loaded already
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=int(_THREADS), user_api="blas")

from shm.errors import ShmError  # noqa: E402  (after the BLAS set-up above)

__version__ = "0.1.0"

_API = {
    "shm.engine.model": ("load_model", "model_from_dict", "Model"),
    "shm.engine.modal": ("model_modes", "complex_modes", "mac", "mpc", "Modes"),
    "shm.engine.cmcm": ("prepare", "Baseline"),
    "shm.engine.measurement": ("Measurement", "Noise"),
    "shm.engine.update": ("update", "UpdateResult"),
    "shm.estimates": ("read_estimate", "parse_estimate", "write_estimate", "make_estimate",
                      "ModalEstimate"),
    "shm.identify.recordings": ("read_recording", "write_recording", "Recording"),
    "shm.identify": ("identify", "merge_setups"),
    "shm.diagnosis.search": ("diagnose",),
    "shm.diagnosis.report": ("Diagnosis",),
    "shm.diagnosis.temperature": ("learn_temperature",),
}
_HOME = {name: module for module, names in _API.items() for name in names}
__all__ = ["ShmError", "__version__", *sorted(_HOME)]


def __getattr__(name: str):
    if name in _HOME:
        value = getattr(importlib.import_module(_HOME[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'shm' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOME))
