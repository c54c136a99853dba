"""Camera adapters: the interface every camera offers the procedure, and its cameras.

`CameraAdapter` (describe, take_image) is the interface; `SimulatedCamera` renders the
virtual bench (it imports `scenes`, so import it from `hardware.simulated` only when
Mitsuba is wanted).
"""
from .adapter import CameraAdapter

__all__ = ["CameraAdapter"]
