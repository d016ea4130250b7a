"""Missing physics: candidate effects, noise, misfit, locate, the search for effects the
model left out, temperature, adoption into the model, and the report.

May import: :mod:`shm.engine`, :mod:`shm.errors`, :mod:`shm.estimates` — not the service.
"""
