"""Camera adapters and positioners: the interfaces the procedure drives, and their kinds.

`CameraAdapter` (describe, take_image) and `Positioner` (move_to) are the interfaces
(`hardware.adapter`). Cameras: `hardware.simulated.SimulatedCamera` renders the virtual
bench (it imports `scenes`, so it is imported from its module only when Mitsuba is
wanted), `hardware.lwdaq.LWDAQCamera` a real BCAM through the field's System Server,
`hardware.replay.ReplayCamera` the images of a folder. Positioners:
`hardware.positioner.ManualPositioner` (the operator) and the stand-in server's own.
"""
from .adapter import CameraAdapter, OperatorAbort, Positioner

__all__ = ["CameraAdapter", "OperatorAbort", "Positioner"]
