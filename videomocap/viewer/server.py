"""The viewer's page, served on 127.0.0.1 or written as one self-contained HTML file.

``ViewerServer`` answers a fixed table of paths: the page, its four files from ``web/``, the
motion description (``data/motion.json``) and the video given, if any. Every other request,
including any path with ``..``, ``%``-escapes, an absolute URL or a symlinked page file, is a
404: no path from a request is ever joined onto a folder. It binds 127.0.0.1 only and answers
only requests whose ``Host`` is that address (or ``localhost``), so another machine cannot reach
it and a web page cannot rebind a name onto it.

``export_html`` writes the same page with its code, its style and the motion data inlined (and
the video, base64, if given): one file that opens from ``file://`` with no network.
"""

from __future__ import annotations

import base64
import json
import mimetypes
import re
import threading
from collections.abc import Callable
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

from videomocap.atomic import write_text_atomic
from videomocap.viewer.sources import ViewSource

WEB_DIR = Path(__file__).resolve().parents[1] / "web"
STYLE = "viewer.css"
SCRIPTS = ("three.min.js", "motion.js", "viewer.js")
MOTION_URL = "data/motion.json"
_VIDEO_TYPES = {".mp4": "video/mp4", ".webm": "video/webm", ".ogv": "video/ogg", ".mov": "video/quicktime"}


def describe(main: ViewSource, compare: ViewSource | None = None, video_url: str | None = None) -> dict:
    """The JSON object the page loads: ``{"main", "compare", "video"}``."""
    return {
        "main": main.payload,
        "compare": compare.payload if compare is not None else None,
        "video": video_url,
    }


def video_type(path: str | Path) -> str:
    """The MIME type of a video file, from its suffix (mp4, webm, ogv, mov)."""
    suffix = Path(path).suffix.lower()
    return _VIDEO_TYPES.get(suffix) or mimetypes.guess_type(str(path))[0] or "application/octet-stream"


def _template(web_dir: Path) -> str:
    return (web_dir / "index.html").read_text(encoding="utf-8")


def _inline_script(code: str, name: str) -> str:
    # Inside <script>, "</script" ends the element and "<!--" changes how it is parsed.
    lowered = code.lower()
    if "</script" in lowered or "<!--" in lowered:
        raise ValueError(f"{name} contains '</script' or '<!--' and cannot be inlined")
    return f"<script>\n{code}\n</script>"


def render_page(web_dir: Path = WEB_DIR, data: dict | None = None) -> str:
    """The page's HTML: linking its files (served), or with everything inlined (``data`` given).

    With ``data`` (``describe``'s object), the style, the scripts and the data are inlined and
    the page loads nothing; without it, the page fetches ``data/motion.json`` from the server.
    """
    page = _template(web_dir)
    if data is None:
        style = f'<link rel="stylesheet" href="{STYLE}">'
        scripts = [f'<script>window.VIDEOMOCAP_SOURCE = "{MOTION_URL}";</script>']
        scripts += [f'<script src="{name}"></script>' for name in SCRIPTS]
    else:
        css = (web_dir / STYLE).read_text(encoding="utf-8")
        if "</style" in css.lower():
            raise ValueError(f"{STYLE} contains '</style'")
        style = f"<style>\n{css}\n</style>"
        # JSON with "<" escaped cannot close the element; the page parses it with JSON.parse.
        text = json.dumps(data, separators=(",", ":")).replace("<", "\\u003c")
        scripts = [f'<script type="application/json" id="videomocap-data">{text}</script>']
        scripts += [_inline_script((web_dir / name).read_text(encoding="utf-8"), name) for name in SCRIPTS]
    for marker, html in (("<!--videomocap:style-->", style), ("<!--videomocap:scripts-->", "\n".join(scripts))):
        if marker not in page:
            raise ValueError(f"{web_dir / 'index.html'} lacks {marker}")
        page = page.replace(marker, html)
    return page


def export_html(
    out: str | Path,
    main: ViewSource,
    compare: ViewSource | None = None,
    video: str | Path | None = None,
    web_dir: Path = WEB_DIR,
) -> Path:
    """Write one self-contained HTML file showing ``main`` (and ``compare``, ``video``), atomically.

    The video, if given, is inlined as base64 (the file grows by 4/3 of the video's size).
    Returns the path written.
    """
    out = Path(out)
    video_url = None
    if video is not None:
        video = Path(video)
        encoded = base64.b64encode(video.read_bytes()).decode("ascii")
        video_url = f"data:{video_type(video)};base64,{encoded}"
    page = render_page(web_dir, describe(main, compare, video_url))
    write_text_atomic(out, page)
    return out


class ViewerServer:
    """An HTTP server on ``127.0.0.1:port`` (``port=0``: a free one) showing one motion.

    ``with ViewerServer(main) as server: server.start(); print(server.url)``; or
    ``server.serve_forever()`` in the foreground (Ctrl-C raises ``KeyboardInterrupt`` there).
    ``web_dir`` is where the page's files are (tests give a copy).
    """

    def __init__(
        self,
        main: ViewSource,
        compare: ViewSource | None = None,
        video: str | Path | None = None,
        port: int = 0,
        web_dir: Path = WEB_DIR,
    ):
        self.web_dir = Path(web_dir)
        self.video = Path(video) if video is not None else None
        if self.video is not None and not self.video.is_file():
            raise FileNotFoundError(f"no such file: {self.video}")
        video_url = None
        if self.video is not None:
            video_url = "data/video" + self.video.suffix.lower()
        self._motion = json.dumps(describe(main, compare, video_url)).encode("utf-8")
        routes: dict[str, Callable[[], tuple[str, bytes | Path]]] = {
            "/": self._page,
            "/index.html": self._page,
            "/" + MOTION_URL: lambda: ("application/json", self._motion),
        }
        for name in (STYLE, *SCRIPTS):
            routes["/" + name] = lambda name=name: self._web_file(name)
        if video_url is not None:
            routes["/" + video_url] = lambda: (video_type(self.video), self.video)
        self.routes = routes
        self.httpd = ThreadingHTTPServer(("127.0.0.1", port), _handler(self))
        self.httpd.daemon_threads = True
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return int(self.httpd.server_address[1])

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/"

    def _page(self) -> tuple[str, bytes]:
        return "text/html; charset=utf-8", render_page(self.web_dir).encode("utf-8")

    def _web_file(self, name: str) -> tuple[str, Path] | None:
        path = self.web_dir / name
        # A page file must be a real file in web_dir itself, not a link to somewhere else.
        if path.is_symlink() or not path.is_file() or path.resolve().parent != self.web_dir.resolve():
            return None
        kind = "text/css" if name.endswith(".css") else "text/javascript"
        return f"{kind}; charset=utf-8", path

    def serve_forever(self) -> None:
        self.httpd.serve_forever(poll_interval=0.2)

    def start(self) -> ViewerServer:
        """Serve in a background (daemon) thread."""
        self._thread = threading.Thread(target=self.serve_forever, name="videomocap-view", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        if self._thread is not None:
            self.httpd.shutdown()
            self._thread.join()
            self._thread = None
        self.httpd.server_close()

    def __enter__(self) -> ViewerServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


_RANGE = re.compile(r"bytes=(\d*)-(\d*)$")


def _handler(server: ViewerServer) -> type[BaseHTTPRequestHandler]:
    class Handler(BaseHTTPRequestHandler):
        server_version = "videomocap-view"
        sys_version = ""

        def log_message(self, format: str, *args: object) -> None:  # quiet: the CLI prints the URL
            pass

        def do_HEAD(self) -> None:
            self._answer(body=False)

        def do_GET(self) -> None:
            self._answer(body=True)

        def _answer(self, body: bool) -> None:
            path = self.path.split("?", 1)[0]
            route = server.routes.get(path)
            found = route() if route is not None else None
            allowed_hosts = (f"127.0.0.1:{server.port}", f"localhost:{server.port}")
            if found is None or self.headers.get("Host") not in allowed_hosts:
                self._send(HTTPStatus.NOT_FOUND, "text/plain; charset=utf-8", b"not found\n", body)
                return
            kind, content = found
            if isinstance(content, Path):
                self._send_file(kind, content, body)
            else:
                self._send(HTTPStatus.OK, kind, content, body)

        def _send(self, status: HTTPStatus, kind: str, data: bytes, body: bool, extra=()) -> None:
            self.send_response(status)
            self.send_header("Content-Type", kind)
            self.send_header("Content-Length", str(len(data)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            for key, value in extra:
                self.send_header(key, value)
            self.end_headers()
            if body:
                self.wfile.write(data)

        def _send_file(self, kind: str, path: Path, body: bool) -> None:
            # Byte ranges, so that the browser can seek in a video.
            size = path.stat().st_size
            start, end, status = 0, size - 1, HTTPStatus.OK
            match = _RANGE.match(self.headers.get("Range", "").strip())
            if match and (match.group(1) or match.group(2)):
                if match.group(1):
                    start = int(match.group(1))
                    end = min(int(match.group(2)), size - 1) if match.group(2) else size - 1
                else:
                    start = max(size - int(match.group(2)), 0)
                if start > end or start >= size:
                    self._send(
                        HTTPStatus.REQUESTED_RANGE_NOT_SATISFIABLE, "text/plain", b"", body,
                        [("Content-Range", f"bytes */{size}")],
                    )
                    return
                status = HTTPStatus.PARTIAL_CONTENT
            with path.open("rb") as file:
                file.seek(start)
                data = file.read(end - start + 1)
            extra = [("Accept-Ranges", "bytes")]
            if status == HTTPStatus.PARTIAL_CONTENT:
                extra.append(("Content-Range", f"bytes {start}-{end}/{size}"))
            try:
                self._send(status, kind, data, body, extra)
            except (BrokenPipeError, ConnectionResetError):
                pass  # the browser dropped a video request it no longer needs

    return Handler


def serve(
    main: ViewSource,
    compare: ViewSource | None = None,
    video: str | Path | None = None,
    port: int = 0,
    open_browser: bool = False,
    announce: Callable[[str], None] = print,
) -> None:
    """Serve the viewer until Ctrl-C (``KeyboardInterrupt``, caught: the server closes cleanly).

    ``announce(url)`` is called once the server listens; ``open_browser`` opens the URL.
    """
    with ViewerServer(main, compare, video, port) as server:
        announce(server.url)
        if open_browser:
            import webbrowser

            webbrowser.open(server.url)
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            pass

