"""``videomocap view``: the server (plain HTTP) and the page, in a real Chromium via Playwright.

The page parses the files and computes forward kinematics in JavaScript; these tests hold its
joint positions to ``skeleton.forward_kinematics`` (AMC), to ``bvh.read_bvh`` and to positions
worked out by hand (BVH), and to the file itself (joints JSON). The browser is Debian's
``chromium`` (``$VIDEOMOCAP_CHROMIUM``, default ``/usr/bin/chromium``); without it or without
the ``playwright`` package the browser tests skip, except under ``CI=true``, where they fail.
``VIDEOMOCAP_WRITE_SCREENSHOT=1`` makes the compare test write ``docs/viewer.png``.
"""

from __future__ import annotations

import gzip
import http.client
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from videomocap.skeleton import forward_kinematics, load_amc, load_asf
from videomocap.viewer import (
    JointsTrack,
    ViewerServer,
    export_html,
    load_source,
    read_joints_json,
    write_joints_json,
)
from videomocap.viewer.server import WEB_DIR

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = os.environ.get("VIDEOMOCAP_CHROMIUM", "/usr/bin/chromium")
# The network is closed and no browser is downloaded: Chromium must not try to phone home.
LAUNCH_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",  # WebGL on the CPU (SwiftShader), as headless CI has no GPU
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
# Clips of three subjects (one at 60 fps), short enough for a 2-core machine.
CLIPS = ["09/09_03.amc.gz", "16/16_49.amc.gz", "60/60_10.amc.gz"]
METRIC_JOINTS = (
    "root lhipjoint rhipjoint lfemur rfemur ltibia rtibia lfoot rfoot lclavicle rclavicle "
    "lhumerus rhumerus lradius rradius lowerneck head"
).split()


def _missing(message: str):
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(message)
    pytest.skip(message)


@pytest.fixture(scope="module")
def browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _missing("playwright is not installed (pip install -e .[view])")
    if not Path(CHROMIUM).exists():
        _missing(f"no Chromium at {CHROMIUM} (apt-get install chromium, or set VIDEOMOCAP_CHROMIUM)")
    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, args=LAUNCH_ARGS)
        yield chromium
        chromium.close()


@pytest.fixture
def page(browser):
    context = browser.new_context(viewport={"width": 960, "height": 600})
    tab = context.new_page()
    errors: list[str] = []
    tab.on("pageerror", lambda error: errors.append(str(error)))
    yield tab
    context.close()
    assert not errors, errors


def clip(cmu_dir: Path, name: str) -> tuple[Path, Path]:
    amc = cmu_dir / name
    return cmu_dir / name.split("/")[0] / (name.split("/")[0] + ".asf.gz"), amc


def python_fk(cmu_dir: Path, name: str) -> tuple[tuple[str, ...], np.ndarray]:
    asf, amc = clip(cmu_dir, name)
    skeleton = load_asf(asf)
    return skeleton.names, forward_kinematics(skeleton, load_amc(amc, skeleton).dofs)


def open_viewer(page, url: str) -> None:
    page.goto(url)
    page.evaluate("() => window.viewer.ready")
    page.wait_for_function("window.viewer.rendered > 0")


def canvas_image(page) -> np.ndarray:
    png = page.locator("#scene").screenshot()
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)  # BGR


def colour_pixels(image: np.ndarray, bgr: tuple[int, int, int], tolerance: int = 60) -> int:
    """Pixels within ``tolerance`` of a colour (the skeletons are lit, so not exact)."""
    distance = np.abs(image.astype(np.int32) - np.array(bgr)).max(axis=2)
    return int((distance < tolerance).sum())


BLUE = (235, 99, 37)  # the main skeleton, #2563eb in BGR
ORANGE = (12, 88, 234)  # the compared one, #ea580c


def assert_joints_equal(js: dict, names, positions: np.ndarray, tolerance: float = 1e-9) -> None:
    """The page's joints equal Python's (the issue asks 1e-6 m; the two agree to ~1e-15)."""
    assert set(js) == set(names)
    error = max(float(np.abs(np.asarray(js[n]) - positions[j]).max()) for j, n in enumerate(names))
    assert error < tolerance, f"max |JS - Python| = {error} m"


# ----------------------------------------------------------------------------- the server


@pytest.fixture
def served(cmu_dir):
    asf, amc = clip(cmu_dir, CLIPS[0])
    with ViewerServer(load_source(amc, asf=asf)) as server:
        server.start()
        yield server


def raw_get(port: int, target: str, host: str | None = None) -> int:
    """Status of ``GET target`` sent as is (urllib would normalise ``..`` away)."""
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        connection.putrequest("GET", target, skip_host=True)
        connection.putheader("Host", host or f"127.0.0.1:{port}")
        connection.endheaders()
        response = connection.getresponse()
        response.read()
        return response.status
    finally:
        connection.close()


def test_listens_on_loopback_only(served):
    assert served.httpd.server_address[0] == "127.0.0.1"
    # The kernel's own table: the listening socket's local address is 127.0.0.1 (0100007F).
    listening = []
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        if state == "0A" and int(local.split(":")[1], 16) == served.port:
            listening.append(local.split(":")[0])
    assert listening == ["0100007F"]
    # Another address of this machine (127.0.0.2 is loopback too, but not bound) is refused.
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection(("127.0.0.2", served.port), timeout=5).close()
    assert raw_get(served.port, "/") == 200


def test_serves_only_the_page_and_its_files(served, cmu_dir):
    port = served.port
    for target in ("/", "/index.html", "/viewer.js", "/motion.js", "/three.min.js", "/viewer.css"):
        assert raw_get(port, target) == 200, target
    with urllib.request.urlopen(served.url + "data/motion.json") as response:
        data = json.load(response)
    assert data["main"]["name"] == "09_03.amc.gz" and data["compare"] is None
    secret = str(cmu_dir / CLIPS[0])
    refused = [
        "/../../../../etc/passwd",
        "/viewer.js/../../../../etc/passwd",
        "/%2e%2e/%2e%2e/%2e%2e/etc/passwd",
        "/..%2f..%2f..%2fetc%2fpasswd",
        "//etc/passwd",
        "/etc/passwd",
        secret,
        "/" + secret,
        "/data/../" + CLIPS[0],
        "/data/09_03.amc.gz",
        "/data/video.mp4",  # no video was given
        f"http://127.0.0.1:{port}/../../etc/passwd",
        "/web/viewer.js",
        "/./viewer.js",
        "/viewer.js%00",
        "/index.html/..",
        "/__init__.py",
        "/../viewer/server.py",
    ]
    for target in refused:
        assert raw_get(port, target) == 404, target
    # A page elsewhere that rebinds a name to 127.0.0.1 sends its own Host: refused.
    assert raw_get(port, "/", host="attacker.example") == 404
    assert raw_get(port, "/", host=f"localhost:{port}") == 200


def test_symlinked_page_file_is_refused(tmp_path, cmu_dir):
    web = tmp_path / "web"
    shutil.copytree(WEB_DIR, web)
    (tmp_path / "secret.txt").write_text("not for the browser")
    (web / "viewer.css").unlink()
    (web / "viewer.css").symlink_to(tmp_path / "secret.txt")
    asf, amc = clip(cmu_dir, CLIPS[0])
    with ViewerServer(load_source(amc, asf=asf), web_dir=web) as server:
        server.start()
        assert raw_get(server.port, "/viewer.js") == 200  # a real file in the copy is served
        assert raw_get(server.port, "/viewer.css") == 404


def test_load_source_errors(tmp_path, cmu_dir):
    from videomocap.errors import FormatError

    with pytest.raises(FormatError, match="expected an .amc, .bvh or joints .json"):
        load_source(cmu_dir / "README.md")
    lonely = tmp_path / "01_01.amc"
    lonely.write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 0 0 0 0 0 0\n")
    with pytest.raises(FileNotFoundError, match="no ASF"):
        load_source(lonely)
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n}\n"
                   "MOTION\nFrames: 2\nFrame Time: 0.1\n0 0 0\n0 0\n")
    with pytest.raises(FormatError, match="bad.bvh.*expected 2 frames x 3 values"):
        load_source(bad)
    packed = tmp_path / "bad.bvh.gz"
    packed.write_bytes(gzip.compress(bad.read_bytes()))
    with pytest.raises(FormatError, match="bad.bvh.gz.*expected 2 frames x 3 values"):
        load_source(packed)
    good = tmp_path / "tiny.bvh.gz"
    good.write_bytes(gzip.compress(TINY_BVH.encode()))
    assert load_source(good).frame_count == 2 and load_source(good).fps == pytest.approx(25)
    broken = tmp_path / "joints.json"
    broken.write_text('{"fps": 30, "joint_names": ["a"], "frames": [{"joints": {"b": [0, 0, 0]}}]}')
    with pytest.raises(FormatError, match="'b' is not in joint_names"):
        load_source(broken)


def test_joints_json_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    positions = rng.normal(size=(5, 3, 3))
    positions[2, 1] = np.nan
    track = JointsTrack(30.0, ("a", "b", "c"), np.arange(5) + 10, np.arange(5) / 30.0, positions, (-1, 0, 1))
    write_joints_json(tmp_path / "j.json", track)
    back = read_joints_json(tmp_path / "j.json")
    np.testing.assert_array_equal(back.positions, positions)
    np.testing.assert_array_equal(back.indices, track.indices)
    np.testing.assert_array_equal(back.timestamps, track.timestamps)
    assert back.parents == track.parents and back.joint_names == track.joint_names
    assert "b" not in json.loads((tmp_path / "j.json").read_text())["frames"][2]["joints"]


def test_cli_serves_until_ctrl_c(cmu_dir, tmp_path):
    asf, amc = clip(cmu_dir, CLIPS[0])
    # --open goes through Python's webbrowser, which runs $BROWSER: here, a recorder of the URL.
    opened = tmp_path / "opened.txt"
    recorder = f"import sys; open({str(opened)!r}, 'w').write(sys.argv[1])"
    env = dict(os.environ, BROWSER=f'{sys.executable} -c "{recorder}" %s')
    process = subprocess.Popen(
        [sys.executable, "-m", "videomocap", "view", str(amc), "--asf", str(asf), "--open"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        line = process.stdout.readline()
        assert line.startswith("videomocap view: http://127.0.0.1:"), line
        url = line.split()[2]
        with urllib.request.urlopen(url) as response:
            assert b"videomocap" in response.read()
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=15)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, stderr
    assert "stopped" in stderr and "Traceback" not in stderr
    assert opened.read_text() == url


def test_cli_export_and_errors(tmp_path, cmu_dir, capsys):
    from videomocap.cli import main

    asf, amc = clip(cmu_dir, CLIPS[0])
    out = tmp_path / "report.html"
    assert main(["view", str(amc), "--asf", str(asf), "--export", str(out)]) == 0
    assert out.stat().st_size > 500_000  # three.js and the AMC are inside
    assert main(["view", str(tmp_path / "missing.amc")]) == 1
    assert main(["view", str(amc), "--asf", str(asf), "--port", "70000"]) == 2
    err = capsys.readouterr().err
    assert "missing.amc" in err and "--port" in err and "Traceback" not in err


# ----------------------------------------------------------------------------- the page


def test_page_draws_and_plays(page, served):
    requests: list[str] = []
    page.on("request", lambda request: requests.append(request.url))
    open_viewer(page, served.url)
    assert page.evaluate("viewer.frameCount") == 128 and page.evaluate("viewer.fps") == 120
    first = canvas_image(page)
    assert first.std() > 10, "the canvas is blank"
    assert colour_pixels(first, BLUE) > 300, "no skeleton drawn"
    assert colour_pixels(first, ORANGE) == 0
    rendered = page.evaluate("viewer.rendered")
    page.evaluate("viewer.setFrame(100)")
    page.wait_for_function(f"viewer.rendered > {rendered}")
    later = canvas_image(page)
    assert np.abs(later.astype(int) - first.astype(int)).max() > 100, "frame 100 draws the same as frame 0"
    assert "frame 100 / 127" in page.inner_text("#frame-label")
    # Plays (and loops), pauses.
    page.evaluate("viewer.setFrame(0)")
    page.click("#play")
    page.wait_for_function("viewer.frame() > 20")
    assert page.evaluate("viewer.isPlaying()")
    page.click("#play")
    stopped = page.evaluate("viewer.frame()")
    page.wait_for_timeout(300)
    assert page.evaluate("viewer.frame()") == stopped and not page.evaluate("viewer.isPlaying()")
    # Only the server was asked for anything.
    assert requests and all(url.startswith(served.url) for url in requests), requests


@pytest.mark.parametrize("name", CLIPS)
def test_page_fk_matches_python(page, cmu_dir, name):
    names, positions = python_fk(cmu_dir, name)
    asf, amc = clip(cmu_dir, name)
    with ViewerServer(load_source(amc, asf=asf)) as server:
        server.start()
        open_viewer(page, server.url)
        T = positions.shape[0]
        assert page.evaluate("viewer.frameCount") == T
        for f in sorted({0, 1, T // 3, (2 * T) // 3, T - 1}):
            assert_joints_equal(page.evaluate(f"viewer.jointsAt({f})"), names, positions[f])


def test_scrubbing(page, served):
    open_viewer(page, served.url)
    box = page.locator("#scrub").bounding_box()
    for fraction in (0.25, 0.8):
        page.mouse.click(box["x"] + fraction * box["width"], box["y"] + box["height"] / 2)
        frame = page.evaluate("viewer.frame()")
        assert abs(frame - fraction * 127) <= 6, (fraction, frame)
        assert f"frame {frame} / 127 · {frame / 120:.3f} s" in page.inner_text("#frame-label")
    page.keyboard.press("ArrowRight")
    assert page.evaluate("viewer.frame()") == frame + 1
    page.keyboard.press("Shift+ArrowLeft")
    assert page.evaluate("viewer.frame()") == frame - 9



def test_orbit_zoom_and_views_move_the_camera(page, served):
    open_viewer(page, served.url)

    def camera():
        return page.evaluate("viewer.camera()")

    front = camera()
    page.mouse.move(480, 300)
    page.mouse.down()
    page.mouse.move(600, 260, steps=5)  # orbit
    page.mouse.up()
    orbited = camera()
    assert np.linalg.norm(np.subtract(orbited["position"], front["position"])) > 0.5
    np.testing.assert_allclose(orbited["target"], front["target"], atol=1e-9)  # orbit keeps the target
    page.mouse.wheel(0, -600)  # zoom in
    page.wait_for_timeout(100)
    zoomed = camera()
    distance = lambda c: np.linalg.norm(np.subtract(c["position"], c["target"]))  # noqa: E731
    assert distance(zoomed) < distance(orbited) - 0.1
    page.click("[data-view=side]")
    side = camera()
    offset = np.subtract(side["position"], side["target"])
    assert abs(offset[0]) > 1 and abs(offset[2]) < 1e-6  # looking along -x
    page.click("[data-view=top]")
    top = np.subtract(camera()["position"], camera()["target"])
    assert top[1] > 1 and np.hypot(top[0], top[2]) < 1e-2


def test_compare_draws_both_with_mpjpe(page, cmu_dir):
    names, a = python_fk(cmu_dir, "09/09_03.amc.gz")
    _, b = python_fk(cmu_dir, "09/09_02.amc.gz")
    index = [names.index(n) for n in METRIC_JOINTS]
    expected = np.linalg.norm(a[: len(b)][:, index] - b[: len(a)][:, index], axis=-1).mean(axis=1)
    asf, amc = clip(cmu_dir, "09/09_03.amc.gz")
    _, other = clip(cmu_dir, "09/09_02.amc.gz")
    with ViewerServer(load_source(amc, asf=asf), load_source(other, asf=asf)) as server:
        server.start()
        open_viewer(page, server.url)
        T = a.shape[0]
        for f in (0, 50, min(T, len(b)) - 1):
            assert abs(page.evaluate(f"viewer.mpjpe({f})") - expected[f]) < 1e-9
            assert_joints_equal(page.evaluate(f"viewer.compareJointsAt({f})"), names, b[f])
        page.evaluate("viewer.setFrame(64)")
        page.wait_for_timeout(200)
        image = canvas_image(page)
        assert colour_pixels(image, BLUE) > 300 and colour_pixels(image, ORANGE) > 300
        assert f"MPJPE {expected[64] * 1000:.1f} mm" in page.inner_text("#mpjpe-label")
        if os.environ.get("VIDEOMOCAP_WRITE_SCREENSHOT") == "1":
            (REPO / "docs").mkdir(exist_ok=True)
            page.screenshot(path=str(REPO / "docs" / "viewer.png"))


def test_exported_html_opens_from_file_url(page, tmp_path, cmu_dir):
    names, positions = python_fk(cmu_dir, CLIPS[1])
    asf, amc = clip(cmu_dir, CLIPS[1])
    out = export_html(tmp_path / "report.html", load_source(amc, asf=asf), load_source(amc, asf=asf))
    url = out.as_uri()
    asked: list[str] = []

    def only_the_file(route):
        asked.append(route.request.url)
        route.continue_() if route.request.url == url else route.abort()

    page.route("**/*", only_the_file)
    open_viewer(page, url)
    assert asked == [url], asked
    assert_joints_equal(page.evaluate("viewer.jointsAt(77)"), names, positions[77])
    assert page.evaluate("viewer.mpjpe(77)") == 0.0  # the same clip compared with itself
    image = canvas_image(page)
    assert image.std() > 10 and colour_pixels(image, BLUE) + colour_pixels(image, ORANGE) > 300


def drop(page, files: list[tuple[str, bytes]]) -> dict:
    """Drop files on the page as a user would (a DataTransfer on a drop event)."""
    payload = [[name, list(data)] for name, data in files]
    return page.evaluate(
        """async (files) => {
            const transfer = new DataTransfer();
            for (const [name, bytes] of files) transfer.items.add(new File([new Uint8Array(bytes)], name));
            window.dispatchEvent(new DragEvent("drop", {dataTransfer: transfer, bubbles: true, cancelable: true}));
            return await viewer.lastDrop;
        }""",
        payload,
    )


def test_drop_asf_amc_then_amc_alone(page, served, cmu_dir):
    open_viewer(page, served.url)
    names, positions = python_fk(cmu_dir, CLIPS[1])
    asf, amc = clip(cmu_dir, CLIPS[1])
    loaded = drop(page, [(asf.name, asf.read_bytes()), (amc.name, amc.read_bytes())])  # gzip'd
    assert loaded == {"name": "16_49.amc", "frameCount": positions.shape[0]}
    assert_joints_equal(page.evaluate("viewer.jointsAt(100)"), names, positions[100])
    # An AMC dropped alone goes on the last skeleton.
    _, other = clip(cmu_dir, "16/16_48.amc.gz")
    skeleton = load_asf(asf)
    expected = forward_kinematics(skeleton, load_amc(other, skeleton).dofs)
    drop(page, [(other.name, other.read_bytes())])
    assert_joints_equal(page.evaluate("viewer.jointsAt(5)"), names, expected[5])


# A two-bone BVH in centimetres whose joint positions are worked out by hand below.
TINY_BVH = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT knee
  {
    OFFSET 0 -50 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 -40 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
0 90 0 0 0 0 0 0 0
10 100 0 90 0 0 0 90 0
"""


def test_bvh_joints_worked_out_by_hand(page, tmp_path):
    path = tmp_path / "tiny.bvh"
    path.write_text(TINY_BVH)
    with ViewerServer(load_source(path)) as server:
        server.start()
        open_viewer(page, server.url)
        assert page.evaluate("viewer.fps") == pytest.approx(25)
        rest = page.evaluate("viewer.jointsAt(0)")
        moved = page.evaluate("viewer.jointsAt(1)")
    np.testing.assert_allclose(rest["hips"], [0, 0.9, 0], atol=1e-12)
    np.testing.assert_allclose(rest["knee_end"], [0, 0, 0], atol=1e-12)
    # Root at (10, 100, 0) cm turned 90 degrees about Z: the thigh (0, -50, 0) points along +x;
    # the knee's Rz(90) Rx(90) (channels compose as written) turns the shin (0, -40, 0) to -z.
    np.testing.assert_allclose(moved["hips"], [0.1, 1.0, 0], atol=1e-12)
    np.testing.assert_allclose(moved["knee"], [0.6, 1.0, 0], atol=1e-12)
    np.testing.assert_allclose(moved["knee_end"], [0.6, 1.0, -0.4], atol=1e-12)


def test_bvh_from_write_bvh_matches_read_bvh(page, tmp_path, cmu_dir):
    bvh = pytest.importorskip("videomocap.bvh", reason="videomocap.bvh not there yet")
    asf, amc = clip(cmu_dir, CLIPS[0])
    skeleton = load_asf(asf)
    motion = load_amc(amc, skeleton)
    path = tmp_path / "09_03.bvh"
    bvh.write_bvh(path, motion)  # centimetres
    parsed = bvh.read_bvh(path)
    origins = parsed.positions() / 100.0
    asf_joints = forward_kinematics(skeleton, motion.dofs)
    with ViewerServer(load_source(path)) as server:
        server.start()
        open_viewer(page, server.url)
        for f in (0, 64, 127):
            js = page.evaluate(f"viewer.jointsAt({f})")
            assert_joints_equal({n: js[n] for n in parsed.names}, parsed.names, origins[f])
            # Each leaf's End Site is the end of that ASF bone.
            for j in parsed.end_sites:
                name = parsed.names[j]
                error = np.abs(np.asarray(js[name + "_end"]) - asf_joints[f, skeleton.names.index(name)]).max()
                assert error < 1e-5, (name, error)  # the BVH text has 6 decimals of centimetres


def test_joints_json_shown_as_written(page, tmp_path, cmu_dir):
    names, world = python_fk(cmu_dir, CLIPS[0])
    # Into a camera frame (x right, y down, z forward), 3 m in front of the camera.
    camera = world * np.array([1.0, -1.0, -1.0]) + np.array([0.0, 1.0, 3.0])
    camera[10, 5] = np.nan  # a joint not seen in frame 10
    parents = tuple(int(p) for p in load_asf(clip(cmu_dir, CLIPS[0])[0]).parents)
    T = camera.shape[0]
    track = JointsTrack(120.0, names, np.arange(T), np.arange(T) / 120.0, camera, parents)
    write_joints_json(tmp_path / "joints.json", track)
    with ViewerServer(load_source(tmp_path / "joints.json")) as server:
        server.start()
        open_viewer(page, server.url)
        for f in (0, 10, T - 1):
            js = page.evaluate(f"viewer.jointsAt({f})")
            for j, name in enumerate(names):
                if np.isnan(camera[f, j]).any():
                    assert js[name] is None
                else:
                    np.testing.assert_allclose(js[name], camera[f, j], atol=1e-12)
        image = canvas_image(page)
        assert colour_pixels(image, BLUE) > 300, "the joints JSON skeleton is not drawn (upside down?)"


def test_video_follows_the_timeline(page, tmp_path, served, cmu_dir):
    # A 4 s VP9 clip at 30 fps (OpenCV's webm plays in browsers; DESIGN.md).
    path = tmp_path / "clip.webm"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"VP90"), 30, (64, 48))
    for i in range(120):
        writer.write(np.full((48, 64, 3), (i * 2) % 255, np.uint8))
    writer.release()
    asf, amc = clip(cmu_dir, CLIPS[2])  # 60 fps, 20 s
    with ViewerServer(load_source(amc, asf=asf), video=path) as server:
        server.start()
        open_viewer(page, server.url)
        page.wait_for_function("document.getElementById('video').readyState >= 1")
        for frame in (60, 150, 30):
            page.evaluate(f"viewer.setFrame({frame})")
            page.wait_for_function(
                f"Math.abs(document.getElementById('video').currentTime - {frame / 60}) < 0.02"
            )
        # Playing runs the motion on past the end of the shorter video (4 s of 20 s).
        page.evaluate("viewer.setFrame(200); viewer.play()")
        page.wait_for_function("viewer.frame() > 270", timeout=10_000)
        page.evaluate("viewer.pause()")
        assert page.evaluate("document.getElementById('video').paused")
        # Range requests, so that the browser can seek.
        request = urllib.request.Request(server.url + "data/video.webm", headers={"Range": "bytes=10-19"})
        with urllib.request.urlopen(request) as response:
            assert response.status == 206 and response.read() == path.read_bytes()[10:20]
    # The exported file carries the video inside it, and still seeks with the timeline.
    out = export_html(tmp_path / "report.html", load_source(amc, asf=asf), video=path)
    open_viewer(page, out.as_uri())
    page.wait_for_function("document.getElementById('video').readyState >= 1")
    page.evaluate("viewer.setFrame(90)")
    page.wait_for_function("Math.abs(document.getElementById('video').currentTime - 1.5) < 0.02")


def test_joints_json_keypoints_without_parents(page, tmp_path, cmu_dir):
    # DESIGN.md's keypoint names, no "parents": the page draws its default keypoint bones.
    names, world = python_fk(cmu_dir, CLIPS[0])
    as_keypoints = {
        "pelvis": "root", "left_hip": "lhipjoint", "right_hip": "rhipjoint", "left_knee": "lfemur",
        "right_knee": "rfemur", "left_ankle": "ltibia", "right_ankle": "rtibia",
        "left_shoulder": "lclavicle", "right_shoulder": "rclavicle", "left_elbow": "lhumerus",
        "right_elbow": "rhumerus", "left_wrist": "lradius", "right_wrist": "rradius",
        "neck": "lowerneck", "head_top": "head",
    }
    camera = world[:, [names.index(n) for n in as_keypoints.values()]] * np.array([1.0, -1.0, -1.0])
    camera += np.array([0.0, 1.0, 3.0])
    T = camera.shape[0]
    track = JointsTrack(120.0, tuple(as_keypoints), np.arange(T), np.arange(T) / 120.0, camera)
    write_joints_json(tmp_path / "keypoints.json", track)
    with ViewerServer(load_source(tmp_path / "keypoints.json")) as server:
        server.start()
        open_viewer(page, server.url)
        assert_joints_equal(page.evaluate("viewer.jointsAt(64)"), tuple(as_keypoints), camera[64])
        assert colour_pixels(canvas_image(page), BLUE) > 300


def test_capture_outputs_in_the_viewer(page, tmp_path):
    """What `videomocap capture` writes (AMC + its ASF, the joints JSON, the overlay) opens in the
    viewer, whose FK of the AMC equals ours and which shows the joints JSON as written."""
    from videomocap.cli import main as cli
    from videomocap.viewer import read_joints_json

    data = REPO / "videomocap" / "data"
    out = tmp_path / "sample.amc"
    assert cli(["capture", str(data / "sample.mp4"), "--keypoints-in", str(data / "sample.keypoints.json"),
                "-o", str(out), "--joints", str(tmp_path / "j.json"), "--overlay", str(tmp_path / "o.mp4"),
                "--max-frames", "20"]) == 0
    skeleton = load_asf(tmp_path / "sample.asf")
    positions = forward_kinematics(skeleton, load_amc(out, skeleton, fps=30).dofs)
    with ViewerServer(load_source(out), video=tmp_path / "o.mp4") as server:  # its rate from the AMC's comment
        server.start()
        open_viewer(page, server.url)
        assert page.evaluate("viewer.fps") == 30
        for f in (0, 19):
            assert_joints_equal(page.evaluate(f"viewer.jointsAt({f})"), skeleton.names, positions[f])
        # dropped on the page, the AMC states its rate to the browser's reader too (CMU's 120 else)
        asf_bytes, amc_bytes = (tmp_path / "sample.asf").read_bytes(), out.read_bytes()
        assert drop(page, [("sample.asf", asf_bytes), ("sample.amc", amc_bytes)])["frameCount"] == 20
        assert page.evaluate("viewer.fps") == 30
        drop(page, [("sample.asf", asf_bytes), ("sample.amc", amc_bytes.replace(b"# frame rate: 30 fps", b"#"))])
        assert page.evaluate("viewer.fps") == 120
    track = read_joints_json(tmp_path / "j.json")
    with ViewerServer(load_source(tmp_path / "j.json")) as server:
        server.start()
        open_viewer(page, server.url)
        js = page.evaluate("viewer.jointsAt(5)")
        for j, name in enumerate(track.joint_names):
            if not np.isnan(track.positions[5, j]).any():
                np.testing.assert_allclose(js[name], track.positions[5, j], atol=1e-9)
        assert colour_pixels(canvas_image(page), BLUE) > 100
