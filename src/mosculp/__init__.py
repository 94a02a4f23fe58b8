"""mosculp: motion sculptures from ordinary video."""
from .errors import MosculpError, NoPersonError, VideoError
from .keypoints.temporal import TemporalConfig, Track
from .pipeline import TrackConfig, fit, track

__version__ = "0.1.0"
__all__ = ["track", "TrackConfig", "TemporalConfig", "Track", "fit", "FitConfig", "BodyFit", "MosculpError",
           "VideoError", "NoPersonError"]


def __getattr__(name):   # the body fit pulls in torch and Anny: load it only when asked for
    if name in ("FitConfig", "BodyFit"):
        from .body import fit as _fit
        return getattr(_fit, name)
    raise AttributeError(name)
