"""The API's errors: :class:`ApiError` and the handlers that answer every refusal the same way.

Every error is ``{"error": message}`` with a 4xx status, one line; a page a browser opened
gets a small HTML page instead.
"""
from __future__ import annotations

import html

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException


class ApiError(Exception):
    """An error answered to the client as ``{"error": message}`` with ``status``."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status, self.message = status, message


def validation_message(errors: list[dict]) -> str:
    """FastAPI's validation errors -> one line: ``bad request: where: what; ...``."""
    return "bad request: " + "; ".join(f"{_where(err)}{_what(err)}" for err in errors)


def _where(err: dict) -> str:
    """The place of one error (``query.start``, ``body.frame``); nothing for the body as a whole."""
    loc = [str(x) for x in err["loc"]]
    return "" if loc == ["body"] or err["type"] == "json_invalid" else ".".join(loc) + ": "


def _what(err: dict) -> str:
    """The reason of one error: a body model's own message as it was raised, else pydantic's."""
    if err["type"] == "json_invalid":
        return "the request body is not JSON"
    if err["loc"] == ("body",) and err["type"] == "missing":
        return "the request body is missing: send a JSON object"
    if err["loc"] == ("body",) and isinstance(err.get("input"), bytes):
        return "the request body must be JSON, sent with Content-Type: application/json"
    if err["loc"] == ("body",) and err["type"] in ("model_attributes_type", "model_type", "dict_type"):
        return "the request body must be a JSON object"
    if err["type"] == "value_error":
        return str(err["ctx"]["error"])
    return err["msg"]


async def api_error(request: Request, e: ApiError):
    """An :class:`ApiError`: JSON for the API, a short page for a browser opening a page."""
    if "text/html" in request.headers.get("accept", "") and not request.url.path.startswith("/api/"):
        return HTMLResponse(f"<!doctype html><title>mosculp: error</title><h1>Error</h1>"
                            f"<p>{html.escape(e.message)}</p><p><a href='/'>back</a></p>", e.status)
    return JSONResponse({"error": e.message}, e.status)


async def http_error(request: Request, e: StarletteHTTPException):
    """Starlette's own errors (no such route, wrong method, static file missing)."""
    return JSONResponse({"error": f"{request.url.path}: {e.detail}"}, e.status_code)


async def bad_request(request: Request, e: RequestValidationError):
    """A query or body that fails validation: 400 (the tests and the page expect 400, not 422)."""
    return JSONResponse({"error": validation_message(e.errors())}, 400)


def install(app: FastAPI) -> None:
    """Register the three handlers on ``app``."""
    app.add_exception_handler(ApiError, api_error)
    app.add_exception_handler(StarletteHTTPException, http_error)
    app.add_exception_handler(RequestValidationError, bad_request)
