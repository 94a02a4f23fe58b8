"""The interactive app (``mosculp serve``): the three windows of MoSculp in the browser.

A thin shell over the library: :mod:`.jobs` keeps uploads as jobs in SQLite and runs
them stage by stage with :func:`mosculp.pipeline.run`; :mod:`.app` is the HTTP API and
serves the static UI (``static/``) and three.js from ``web/node_modules``.
"""
from .config import ServeConfig

__all__ = ["ServeConfig"]
