"""shm — structural health monitoring with cross-model cross-mode (CMCM) model updating."""

from shm.errors import ShmError

__version__ = "0.1.0"
__all__ = ["ShmError", "__version__"]
