"""The operator's dashboard: static files served over plain HTTP on the uplink's port.

The dashboard (``onboard/uplink/web/``: HTML, CSS and JavaScript modules, no build step and
nothing fetched from elsewhere) is a client of the documented uplink protocol like any other;
the robot only hands its files to a browser. :func:`http_response` is the websockets server's
``process_request`` hook: a request that asks for a WebSocket upgrade goes on to the handshake
(whatever its path, as the protocol says); any other ``GET`` is answered here with one of the
shipped files, ``404`` for a name that is not one of them. The set of files is read once, when
the server starts, so a request can never reach outside the folder.

Every response forbids caching beyond revalidation (a robot's update must not leave an old
page talking to a new protocol) and carries a content security policy that lets the page load
its own files and open a WebSocket to the robot, nothing else.
"""

from __future__ import annotations

import email.utils
import hashlib
import http
import mimetypes
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources

from websockets.asyncio.server import ServerConnection
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

WEB_PACKAGE = "onboard.uplink"
WEB_FOLDER = "web"

_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".svg": "image/svg+xml",
    ".png": "image/png",
    ".ico": "image/x-icon",
    ".json": "application/json",
    ".txt": "text/plain; charset=utf-8",
}

CONTENT_SECURITY_POLICY = (
    "default-src 'self'; connect-src 'self' ws: wss:; img-src 'self' data:; "
    "style-src 'self'; script-src 'self'; object-src 'none'; base-uri 'none'; "
    "frame-ancestors 'none'; form-action 'none'"
)
"""``connect-src`` names ws: and wss: besides 'self': older browsers do not count a
WebSocket to the page's own host as 'self'."""


@dataclass(frozen=True, slots=True)
class StaticFile:
    body: bytes
    content_type: str
    etag: str


def load_web_files() -> dict[str, StaticFile]:
    """The shipped dashboard files by URL path (``/`` is ``index.html``)."""
    files: dict[str, StaticFile] = {}
    root = resources.files(WEB_PACKAGE).joinpath(WEB_FOLDER)
    for entry in root.iterdir():
        if not entry.is_file() or entry.name.startswith("."):
            continue
        suffix = "." + entry.name.rsplit(".", 1)[-1] if "." in entry.name else ""
        content_type = _TYPES.get(suffix) or mimetypes.guess_type(entry.name)[0]
        if content_type is None:
            continue
        body = entry.read_bytes()
        etag = '"' + hashlib.sha256(body).hexdigest()[:16] + '"'
        files["/" + entry.name] = StaticFile(body, content_type, etag)
    if "/index.html" in files:
        files["/"] = files["/index.html"]
    return files


def _response(status: http.HTTPStatus, body: bytes, content_type: str, etag: str = "") -> Response:
    headers = Headers(
        [
            ("Date", email.utils.formatdate(usegmt=True)),
            ("Connection", "close"),
            ("Content-Length", str(len(body))),
            ("Content-Type", content_type),
            ("Cache-Control", "no-cache"),
            ("X-Content-Type-Options", "nosniff"),
            ("Referrer-Policy", "no-referrer"),
            ("Content-Security-Policy", CONTENT_SECURITY_POLICY),
        ]
    )
    if etag:
        headers["ETag"] = etag
    return Response(status.value, status.phrase, headers, body)


def is_websocket_request(request: Request) -> bool:
    """Whether the request asks for a WebSocket upgrade (RFC 6455 §4.2.1: ``Upgrade``
    holds ``websocket``, case-insensitively, among its tokens)."""
    upgrade = ",".join(request.headers.get_all("Upgrade"))
    return any(token.strip().lower() == "websocket" for token in upgrade.split(","))


def http_response(files: dict[str, StaticFile], request: Request) -> Response | None:
    """None for a WebSocket upgrade (the handshake goes on), else the HTTP answer."""
    if is_websocket_request(request):
        return None
    path = request.path.split("?", 1)[0].split("#", 1)[0]
    found = files.get(path)
    if found is None:
        return _response(
            http.HTTPStatus.NOT_FOUND, f"{path[:200]}: no such file\n".encode(), _TYPES[".txt"]
        )
    if found.etag in request.headers.get("If-None-Match", ""):
        return _response(http.HTTPStatus.NOT_MODIFIED, b"", found.content_type, found.etag)
    return _response(http.HTTPStatus.OK, found.body, found.content_type, found.etag)


def make_process_request(
    files: dict[str, StaticFile],
) -> Callable[[ServerConnection, Request], Response | None]:
    """A ``process_request`` hook for ``websockets.asyncio.server.serve`` over ``files``."""

    def process_request(_connection: ServerConnection, request: Request) -> Response | None:
        return http_response(files, request)

    return process_request
