"""Errors a user can act on.

Every stage raises :class:`MosculpError` (or a subclass) for bad input; the
command line prints its one-line message and exits with code 2, no traceback.
"""


class MosculpError(Exception):
    """A problem with the user's input or setup, stated in one line."""


class VideoError(MosculpError):
    """The input is not a readable video / image folder, or has no frames."""


class NoPersonError(MosculpError):
    """No person was found in the clip (or not the one asked for)."""


class SetupError(MosculpError):
    """A required package or model file is missing."""
