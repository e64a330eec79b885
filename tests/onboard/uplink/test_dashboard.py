"""The dashboard's files over plain HTTP on the uplink's port, beside the WebSocket."""

from __future__ import annotations

import asyncio
import json
import shutil
import ssl
import subprocess
from pathlib import Path

import pytest
from websockets.asyncio.client import connect

from onboard.uplink.dashboard import load_web_files
from protocol import uplink as u
from tests.hostlink.robotfake import TOKEN, running_server, write_token


@pytest.fixture
def token_file(tmp_path: Path) -> Path:
    return write_token(tmp_path)


async def _get(port: int, path: str, headers: str = "") -> tuple[int, dict[str, str], bytes]:
    """One HTTP/1.1 GET over a plain socket: (status, headers lower-cased, body)."""
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    writer.write(f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n{headers}\r\n".encode())
    await writer.drain()
    raw = await asyncio.wait_for(reader.read(), 5.0)  # the server closes after one response
    writer.close()
    head, _, body = raw.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    status = int(lines[0].split()[1])
    fields = {}
    for line in lines[1:]:
        name, _, value = line.partition(":")
        fields[name.strip().lower()] = value.strip()
    return status, fields, body


def test_the_shipped_files_are_all_there() -> None:
    files = load_web_files()
    for name in ("/", "/index.html", "/app.js", "/link.js", "/mapview.js", "/style.css"):
        assert name in files, name
    assert files["/app.js"].content_type.startswith("text/javascript")
    index = files["/"].body.decode()
    for mark in ('data-testid="map"', 'data-testid="estop"', 'data-testid="mode"'):
        assert mark in index
    # nothing is fetched from another host: every src/href is a file of ours
    for f in files.values():
        text = f.body.decode("utf-8", "replace")
        assert "http://" not in text.replace("http://www.w3.org/2000/svg", "")
        assert "https://" not in text


async def test_get_serves_the_page_and_its_files_and_the_websocket_still_works(
    token_file: Path,
) -> None:
    async with running_server(token_file) as run:
        status, headers, body = await _get(run.port, "/")
        assert status == 200
        assert headers["content-type"] == "text/html; charset=utf-8"
        assert b'data-testid="map"' in body
        assert int(headers["content-length"]) == len(body)
        assert "default-src 'self'" in headers["content-security-policy"]
        assert headers["cache-control"] == "no-cache"
        status, headers, body = await _get(run.port, "/app.js?v=1")
        assert (status, headers["content-type"]) == (200, "text/javascript; charset=utf-8")
        etag = headers["etag"]
        status, _, body = await _get(run.port, "/app.js", f"If-None-Match: {etag}\r\n")
        assert (status, body) == (304, b"")
        for path in ("/nope.js", "/../pyproject.toml", "/web/app.js", "/%2e%2e/server.py"):
            status, _, body = await _get(run.port, path)
            assert status == 404, path
        # an HTTP request is not a connection: the counters do not move
        assert run.server.counters().connections == 0
        async with connect(run.url, proxy=None) as ws:
            await ws.send(json.dumps({"type": "hello", "protocol": 2, "token": TOKEN}))
            welcome = u.parse_server_message(await ws.recv())
            assert isinstance(welcome, u.Welcome)


async def test_with_the_dashboard_off_every_request_is_a_handshake(token_file: Path) -> None:
    async with running_server(token_file, dashboard=False) as run:
        status, _, _ = await _get(run.port, "/")
        assert status == 426  # websockets: "Upgrade Required"


@pytest.fixture
def tls_pair(tmp_path: Path) -> tuple[Path, Path]:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(
        [
            "openssl",
            "req",
            "-x509",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-days",
            "1",
            "-subj",
            "/CN=127.0.0.1",
            "-keyout",
            str(key),
            "-out",
            str(cert),
        ],
        check=True,
        capture_output=True,
    )
    return cert, key


async def test_over_tls_the_page_is_https_and_the_websocket_wss(
    token_file: Path, tls_pair: tuple[Path, Path]
) -> None:
    cert, key = tls_pair
    client_tls = ssl.create_default_context(cafile=str(cert))
    client_tls.check_hostname = False
    async with running_server(token_file, tls_cert_file=cert, tls_key_file=key) as run:
        reader, writer = await asyncio.open_connection("127.0.0.1", run.port, ssl=client_tls)
        writer.write(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        raw = await asyncio.wait_for(reader.read(), 5.0)
        writer.close()
        assert raw.startswith(b"HTTP/1.1 200 OK") and b'data-testid="map"' in raw
        url = f"wss://127.0.0.1:{run.port}/"
        async with connect(url, ssl=client_tls, proxy=None) as ws:
            await ws.send(json.dumps({"type": "hello", "protocol": 2, "token": TOKEN}))
            assert isinstance(u.parse_server_message(await ws.recv()), u.Welcome)
