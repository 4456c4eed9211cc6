"""``videomocap view``: a local web viewer for motions (ASF/AMC, BVH, joints JSON).

The page (``videomocap/web/``: HTML, CSS, plain JavaScript and a vendored three.js) parses the
motion and computes forward kinematics itself, so files dropped on it work without the server;
this package checks the files in Python, serves the page on 127.0.0.1 and exports it as one
self-contained HTML file.
"""

from __future__ import annotations

from videomocap.viewer.joints_json import JointsTrack, read_joints_json, write_joints_json
from videomocap.viewer.server import ViewerServer, export_html, render_page, serve
from videomocap.viewer.sources import ViewSource, load_source

__all__ = [
    "JointsTrack",
    "ViewSource",
    "ViewerServer",
    "export_html",
    "load_source",
    "read_joints_json",
    "render_page",
    "serve",
    "write_joints_json",
]
