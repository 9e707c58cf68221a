"""The viewer's web server: the host page, the prebuilt Foxglove bundle and the files it opens.

Foxglove's remote-file source reads an MCAP by HTTP range requests (it refuses a
server without `Accept-Ranges: bytes`), which Python's own file server does not
answer, so this one does: files are served only when registered by `serve`,
under a name of the server's choosing, never from a path the request names.
"""

from __future__ import annotations

import mimetypes
import re
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import quote, unquote, urlsplit

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]
NODE = REPO / "build" / "viewer"  # `make viewer`: studio-base, react, react-dom, playwright-core
MODULES = NODE / "node_modules"
PAGES = {"/": HERE / "index.html", "/index.html": HERE / "index.html", "/host.js": HERE / "host.js"}
BUNDLE_PREFIXES = ("/node_modules/@foxglove/studio-base/assets/", "/node_modules/react/umd/",
                   "/node_modules/react-dom/umd/")
RANGE = re.compile(r"bytes=(\d*)-(\d*)$")
mimetypes.add_type("application/wasm", ".wasm")
mimetypes.add_type("text/javascript", ".js")


class ViewerHost:
    """A server on a free loopback port; `url_of` gives the page that opens a trace."""

    def __init__(self) -> None:
        self.files: dict[str, Path] = {}
        host = self

        class Handler(_Handler):
            def lookup(self, path: str) -> Path | None:
                return host.lookup(path)

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.server.daemon_threads = True
        self.origin = f"http://127.0.0.1:{self.server.server_address[1]}"
        self.thread = threading.Thread(target=self.server.serve_forever, name="viewer-host", daemon=True)
        self.thread.start()

    def serve(self, path: Path) -> str:
        """The URL of ``path`` on this server (the file name is kept: Foxglove picks its reader by
        the extension)."""
        key = f"/files/{len(self.files)}/{path.name}"
        self.files[key] = path.resolve()
        return self.origin + quote(key)

    def url_of(self, source: str, layout: Path | None = None) -> str:
        """The viewer opening ``source``: a trace file, or a live view's ws:// URL as printed."""
        if source.startswith(("ws://", "wss://")):
            query = f"ds=foxglove-websocket&ds.url={quote(source, safe='')}"
        else:
            query = f"ds=remote-file&ds.url={quote(self.serve(Path(source)), safe='')}"
        if layout is not None:
            query += f"&layout={quote(self.serve(layout), safe='')}"
        return f"{self.origin}/?{query}"

    def lookup(self, path: str) -> Path | None:
        if path in PAGES:
            return PAGES[path]
        if path in self.files:
            return self.files[path]
        if path.startswith(BUNDLE_PREFIXES) and ".." not in path:
            return MODULES / path.removeprefix("/node_modules/")
        return None

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


class _Handler(BaseHTTPRequestHandler):
    def lookup(self, path: str) -> Path | None:  # replaced by ViewerHost
        raise NotImplementedError

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 (the base's name)
        pass  # the page loads ~100 files; the tests report what failed, not every request

    def do_HEAD(self) -> None:  # noqa: N802 (the base's name)
        self.answer(body=False)

    def do_GET(self) -> None:  # noqa: N802
        self.answer(body=True)

    def answer(self, body: bool) -> None:
        path = self.lookup(unquote(urlsplit(self.path).path))
        if path is None or not path.is_file():
            self.send_error(HTTPStatus.NOT_FOUND)
            return
        size = path.stat().st_size
        start, end = 0, size - 1
        wanted = RANGE.match(self.headers.get("Range", ""))
        if wanted:
            first, last = wanted.groups()
            if first:
                start, end = int(first), min(int(last), size - 1) if last else size - 1
            elif last:
                start = max(0, size - int(last))
            if start > end or start >= size:
                self.send_response(HTTPStatus.REQUESTED_RANGE_NOT_SATISFIABLE)
                self.send_header("Content-Range", f"bytes */{size}")
                self.end_headers()
                return
        self.send_response(HTTPStatus.PARTIAL_CONTENT if wanted else HTTPStatus.OK)
        self.send_header("Content-Type", mimetypes.guess_type(path.name)[0] or "application/octet-stream")
        self.send_header("Accept-Ranges", "bytes")
        self.send_header("Content-Length", str(end - start + 1))
        if wanted:
            self.send_header("Content-Range", f"bytes {start}-{end}/{size}")
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        if not body:
            return
        with open(path, "rb") as stream:
            stream.seek(start)
            left = end - start + 1
            while left > 0:
                chunk = stream.read(min(left, 1 << 20))
                if not chunk:
                    break
                self.wfile.write(chunk)
                left -= len(chunk)
