"""Operational modal analysis: accelerations in, complex modes (``shm.modal/1``) out.

- :func:`identify` — SSI-COV with automatic interpretation and bootstrap uncertainty;
- :func:`merge_setups` — one set of shapes from several setups sharing channels; each mode is
  merged over the setups where it is seen and reports the DOFs it covers.
"""

from shm.identify.core import IdentificationResult, IdentifiedMode, identify, identify_covariances
from shm.identify.multisetup import MergedMode, MergeResult, merge_setups, spectral_similarity
from shm.identify.stabilization import Criteria
from shm.modal import mac, mpc

__all__ = [
    "Criteria",
    "IdentificationResult",
    "IdentifiedMode",
    "MergeResult",
    "MergedMode",
    "identify",
    "identify_covariances",
    "mac",
    "merge_setups",
    "mpc",
    "spectral_similarity",
]
