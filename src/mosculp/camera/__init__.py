"""The camera's motion over a clip, from the background: static, turning and zooming, or travelling.

:func:`~mosculp.camera.motion.estimate_motion` follows corners outside the person
(:mod:`.features`) and fits a camera turning and zooming about its centre (:mod:`.adjust`);
:class:`~mosculp.camera.motion.CameraMotion` is the result (``camera.npz``).
"""
from .motion import CameraMotion, estimate_motion

__all__ = ["CameraMotion", "estimate_motion"]
