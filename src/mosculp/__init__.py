"""mosculp: motion sculptures from ordinary video."""
from .config import FitConfig, RenderConfig, RunConfig, SculptConfig, TemporalConfig, TrackConfig
from .errors import MosculpError, NoPersonError, VideoError
from .keypoints.temporal import Track
from .pipeline import fit, run, track
from .workdir import WorkDir

__version__ = "0.1.0"
__all__ = ["track", "fit", "run", "RunConfig", "TrackConfig", "TemporalConfig", "FitConfig", "SculptConfig",
           "RenderConfig", "Track", "BodyFit", "WorkDir", "MosculpError", "VideoError", "NoPersonError"]


def __getattr__(name):   # the body fit pulls in torch and Anny: load it only when asked for
    if name == "BodyFit":
        from .body.fit import BodyFit
        return BodyFit
    raise AttributeError(name)
