"""mosculp: motion sculptures from ordinary video."""
from .errors import MosculpError, NoPersonError, VideoError
from .keypoints.temporal import TemporalConfig, Track
from .pipeline import TrackConfig, track

__version__ = "0.1.0"
__all__ = ["track", "TrackConfig", "TemporalConfig", "Track", "MosculpError", "VideoError", "NoPersonError"]
