"""The CMCM engine: structural models, element kernels, complex modes, the cross-model
cross-mode solve (Eqs. 10–19) and the expansion of unmeasured DOFs.

May import: :mod:`shm.errors`, :mod:`shm.estimates` — nothing above (no I/O but model files).
"""
