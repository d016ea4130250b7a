"""Operational modal analysis: recordings (CSV, NPZ, UFF 58, ASC) in, complex modes
(``shm.modal/1`` estimates) out.

May import: :mod:`shm.engine`, :mod:`shm.errors`, :mod:`shm.estimates` — not the diagnosis, the
service or the simulators (simulated recordings come from :mod:`shm.simulate.ambient`).

- :func:`identify` — the band's plan (:mod:`.plan`: decimation and lags), channel health
  (:mod:`.health`), SSI-COV with automatic interpretation and bootstrap uncertainty, shapes in
  one quantity (:mod:`.quantity`); :mod:`.diagram` draws its stabilization diagram;
- :func:`merge_setups` — one set of shapes from several setups sharing channels; each mode is
  merged over the setups where it is seen and reports the DOFs it covers.
"""

from shm.engine.modal import mac, mpc
from shm.identify.core import IdentificationResult, IdentifiedMode, identify, identify_covariances
from shm.identify.health import ChannelReport
from shm.identify.multisetup import MergedMode, MergeResult, merge_setups, spectral_similarity
from shm.identify.stabilization import Criteria

__all__ = [
    "ChannelReport",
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
