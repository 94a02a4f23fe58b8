"""What every request passes before a route sees it (a pure ASGI middleware, :class:`Guard`):

- **Host**: only the trusted names (loopback names, the ``--host`` address and
  ``--allow-host`` names) are served: a page on another name that resolves here (DNS
  rebinding) gets 421.
- **Cross-origin writes**: a state-changing request (POST, PUT, PATCH, DELETE) is refused
  (403) when its ``Origin`` is not this server or its ``Sec-Fetch-Site`` says another site
  sent it, and (415) unless its type is JSON, a video (or ``application/octet-stream``) or
  a multipart form (an upload may also come untyped, as command-line tools send files):
  a cross-origin page can send ``text/plain`` without asking, never JSON.
- **Token**: with ``--token``, every request carries it (``Authorization: Bearer``, the
  ``mosculp_token`` cookie, or ``?token=`` once, which sets the cookie).
- **Bounded bodies**: JSON bodies at most :data:`JSON_LIMIT` bytes (413), parsed here once so
  that malformed or absurdly nested JSON is a 400, never a 500; every body's chunks must keep
  coming (a stalled body is cut after ``body_timeout_s``: the route sees a disconnect).
- **Headers** on every answer: ``X-Content-Type-Options: nosniff``, a CSP with
  ``frame-ancestors 'none'``, ``X-Frame-Options: DENY``, ``Referrer-Policy: no-referrer``.

Refusals are ``{"error": message}`` JSON, one line, like every other refusal of the API.
"""
from __future__ import annotations

import asyncio
import hmac
import json
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

#: largest JSON request body, bytes
JSON_LIMIT = 2 ** 20
#: deepest nesting of a JSON request body (none of the API's bodies nests more than 3)
JSON_DEPTH = 32
LOOPBACK = ("127.0.0.1", "localhost", "::1", "[::1]")
WRITES = ("POST", "PUT", "PATCH", "DELETE")
SECURITY_HEADERS = [(b"x-content-type-options", b"nosniff"),
                    (b"content-security-policy", b"frame-ancestors 'none'; object-src 'none'; base-uri 'self'"),
                    (b"x-frame-options", b"DENY"), (b"referrer-policy", b"no-referrer")]


class Refusal(Exception):
    """A request refused with ``status`` and a one-line ``message``."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status, self.message = status, message


@dataclass(frozen=True)
class Policy:
    """Who may talk to the server: ``hosts`` (names, lower case, no port) and ``token`` (None: none)."""
    hosts: frozenset[str]
    token: str | None = None
    body_timeout_s: float = 30.0

    @classmethod
    def of(cls, host: str, allow_hosts: tuple[str, ...] = (), token: str | None = None,
           body_timeout_s: float = 30.0) -> "Policy":
        names = {h.lower().strip("[]") for h in (*LOOPBACK, host, *allow_hosts) if h}
        names.discard("0.0.0.0")
        names.discard("::")
        return cls(frozenset(names), token or None, body_timeout_s)


def host_name(value: str) -> str:
    """A ``Host`` header or an origin's netloc -> its name, lower case, without port or brackets."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[1:value.find("]")] if "]" in value else value[1:]
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


def check_host(headers: dict[str, str], policy: Policy) -> None:
    """421 unless the request's ``Host`` is one of the policy's names."""
    host = host_name(headers.get("host", ""))
    if host not in policy.hosts:
        raise Refusal(421, f"host {host or '(none)'!r} is not served here: open http://127.0.0.1:PORT/ "
                           f"or start mosculp serve with --allow-host {host or 'NAME'}")


def check_origin(method: str, headers: dict[str, str], policy: Policy) -> None:
    """403 for a state-changing request another site sent: its ``Origin`` names another host
    or ``Sec-Fetch-Site`` says ``cross-site``/``same-site``."""
    if method not in WRITES:
        return
    origin = headers.get("origin")
    if origin is not None and (origin == "null" or host_name(urlsplit(origin).netloc) not in policy.hosts):
        raise Refusal(403, f"a request from {origin} may not change anything here: use the page this server serves")
    site = headers.get("sec-fetch-site")
    if site in ("cross-site", "same-site"):
        raise Refusal(403, "a request from another site may not change anything here: use the page this server serves")


def check_content_type(method: str, path: str, headers: dict[str, str]) -> str:
    """The kind of a state-changing request's body (``json``, ``video``, ``form`` or ``none``);
    415 for any other type (``text/plain`` is what a cross-origin page may send unasked)."""
    if method not in WRITES:
        return "none"
    ctype = headers.get("content-type", "").split(";")[0].strip().lower()
    length = headers.get("content-length")
    if not ctype and (length in (None, "0")) and "transfer-encoding" not in headers:
        return "none"
    if ctype == "application/json":
        return "json"
    if path.rstrip("/") == "/api/jobs":
        if not ctype or ctype.startswith("video/") or ctype in ("application/octet-stream", "image/gif"):
            return "video"
        if ctype == "multipart/form-data":
            return "form"
        raise Refusal(415, f"an upload is sent as the video file (Content-Type video/* or "
                           f"application/octet-stream) or as a multipart form, not {ctype or 'no type'}")
    raise Refusal(415, f"send JSON (Content-Type: application/json), not {ctype or 'no type'}")


def check_token(headers: dict[str, str], query: str, policy: Policy) -> bool:
    """Whether the request carries the policy's token (always, without one); True also when it
    came as ``?token=`` (the answer then sets the cookie)."""
    if policy.token is None:
        return False
    given = headers.get("authorization", "").removeprefix("Bearer ").strip()
    for part in headers.get("cookie", "").split(";"):
        k, _, v = part.strip().partition("=")
        if k == "mosculp_token":
            given = given or v
    from_query = parse_qs(query).get("token", [""])[0]
    if hmac.compare_digest(from_query.encode(), policy.token.encode()):
        return True
    if not hmac.compare_digest(given.encode(), policy.token.encode()):
        raise Refusal(401, "this server needs its token: open the address mosculp serve printed (it ends in ?token=...)")
    return False


def json_depth(data: bytes) -> int:
    """The deepest nesting of brackets in JSON text, outside strings (no recursion)."""
    depth = best = 0
    in_str = esc = False
    for c in data.decode("utf-8", "replace"):
        if in_str:
            if esc:
                esc = False
            elif c == "\\":
                esc = True
            elif c == '"':
                in_str = False
        elif c == '"':
            in_str = True
        elif c in "[{":
            depth += 1
            best = max(best, depth)
        elif c in "]}":
            depth -= 1
    return best


def check_json(body: bytes) -> None:
    """400 for a JSON body that is not JSON, nests deeper than :data:`JSON_DEPTH` or holds
    a non-finite number (``NaN``, ``Infinity``, ``1e400``)."""
    if not body.strip():
        return
    if json_depth(body) > JSON_DEPTH:
        raise Refusal(400, f"bad request: the JSON body nests deeper than {JSON_DEPTH} levels")

    def finite(s: str) -> float:
        x = float(s)
        if x != x or x in (float("inf"), float("-inf")):
            raise ValueError(f"{s} is not a finite number")
        return x

    def constant(s: str):
        raise ValueError(f"{s} is not a finite number")

    try:
        json.loads(body, parse_float=finite, parse_constant=constant)
    except (ValueError, RecursionError) as e:
        raise Refusal(400, f"bad request: the request body is not valid JSON ({str(e).splitlines()[0][:120]})") from None


class Guard:
    """The ASGI middleware applying a :class:`Policy` (see the module's docstring)."""

    def __init__(self, app, policy: Policy):
        self.app, self.policy = app, policy

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        method, path = scope["method"], scope["path"]
        set_cookie = False
        try:
            check_host(headers, self.policy)
            set_cookie = check_token(headers, scope.get("query_string", b"").decode("latin-1"), self.policy)
            check_origin(method, headers, self.policy)
            kind = check_content_type(method, path, headers)
            if kind == "json":
                body = await self._json_body(headers, receive)
                receive = _replay(body, receive)
            elif kind != "none":
                receive = _timed(receive, self.policy.body_timeout_s)
        except Refusal as r:
            return await _refuse(send, r)
        extra = [(b"set-cookie", f"mosculp_token={self.policy.token}; HttpOnly; SameSite=Strict; Path=/".encode())] \
            if set_cookie else []

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                message = dict(message, headers=list(message.get("headers", [])) + SECURITY_HEADERS + extra)
            await send(message)

        await self.app(scope, receive, send_with_headers)

    async def _json_body(self, headers: dict[str, str], receive) -> bytes:
        """The whole JSON body (at most :data:`JSON_LIMIT` bytes, each chunk within the timeout), checked."""
        length = headers.get("content-length", "")
        if length.isdigit() and int(length) > JSON_LIMIT:
            raise Refusal(413, f"the JSON body is {int(length) / 2**20:.1f} MB; the limit is {JSON_LIMIT // 2**20} MB")
        chunks, size = [], 0
        while True:
            try:
                msg = await asyncio.wait_for(receive(), self.policy.body_timeout_s)
            except asyncio.TimeoutError:
                raise Refusal(408, f"the request body stalled for {self.policy.body_timeout_s:g} s") from None
            if msg["type"] == "http.disconnect":
                raise Refusal(400, "the client went away before sending the whole body")
            chunk = msg.get("body", b"")
            size += len(chunk)
            if size > JSON_LIMIT:
                raise Refusal(413, f"the JSON body is over the limit of {JSON_LIMIT // 2**20} MB")
            chunks.append(chunk)
            if not msg.get("more_body"):
                break
        body = b"".join(chunks)
        check_json(body)
        return body


def _replay(body: bytes, receive):
    """A ``receive`` that hands ``body`` once, then passes on what the client sends (a disconnect)."""
    sent = False

    async def replay():
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay


def _timed(receive, timeout_s: float):
    """``receive`` with each body chunk due within ``timeout_s``: a stalled body reads as a disconnect."""
    async def timed():
        try:
            return await asyncio.wait_for(receive(), timeout_s)
        except asyncio.TimeoutError:
            return {"type": "http.disconnect"}

    return timed


async def _refuse(send, r: Refusal) -> None:
    body = json.dumps({"error": r.message}).encode()
    await send({"type": "http.response.start", "status": r.status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            *SECURITY_HEADERS]})
    await send({"type": "http.response.body", "body": body})
