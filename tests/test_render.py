"""render: pictures land where the camera model says, and the files are what they claim to be."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import require_data
from PIL import Image

from videomocap.render import Camera, SkeletonPainter, render_motion
from videomocap.skeleton import load_amc, load_asf


@pytest.fixture(scope="module")
def walk():
    cmu = require_data("cmu")
    return load_amc(cmu / "07" / "07_01.amc.gz", load_asf(cmu / "07" / "07.asf.gz"))


def test_camera_projection_is_a_pinhole_in_opencv_convention():
    camera = Camera(np.array([0.0, 1.0, 0.0]), yaw=0.0, pitch=0.0, distance=4.0, width=640, height=480)
    rotation, translation = camera.world_to_camera()
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    uv, z = camera.project(np.array([[0.0, 1.0, 0.0], [0.0, 2.0, 0.0], [1.0, 1.0, 0.0]]))
    np.testing.assert_allclose(uv[0], [319.5, 239.5])
    assert z[0] == pytest.approx(4.0)
    assert uv[1, 1] < uv[0, 1]  # up in the world is up in the image (smaller v)
    # Looking from +Z towards -Z (OpenGL's default view), world +X is to the right: not mirrored.
    assert uv[2, 0] > uv[0, 0]
    f = 0.5 * 640 / np.tan(np.radians(50) / 2)
    assert uv[1, 1] == pytest.approx(239.5 - f * 1.0 / 4.0)


def test_joints_are_drawn_at_their_projections(walk):
    grounded = walk.grounded()
    skeleton = walk.skeleton
    painter = SkeletonPainter(skeleton.names, skeleton.parents, grounded.positions(), size=(320, 240))
    image = painter.draw(100)
    uv, z = painter.camera(100).project(grounded.positions()[100])
    head = np.round(uv[skeleton.index("head")]).astype(int)
    assert image[head[1], head[0]].min() > 200  # a white joint dot
    assert image[5, 300].tolist() == [28, 30, 36]  # background where nothing is drawn
    assert image.std() > 5


def test_mp4_is_h264_with_the_right_frames(walk, tmp_path):
    out = render_motion(walk[:120], tmp_path / "walk.mp4", size=(320, 240), out_fps=30, progress=False)
    capture = cv2.VideoCapture(str(out))
    assert capture.isOpened()
    fourcc = int(capture.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode()
    assert fourcc.lower() in ("avc1", "h264")
    count = 0
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        count += 1
        assert frame.shape == (240, 320, 3)
    assert count == 30 and capture.get(cv2.CAP_PROP_FPS) == pytest.approx(30.0)
    assert not list(tmp_path.glob(".*"))  # no temporary left behind


def test_gif_and_contact_sheet(walk, tmp_path):
    gif = render_motion(walk[:60], tmp_path / "w.gif", size=(160, 120), out_fps=30, progress=False)
    with Image.open(gif) as image:
        assert image.n_frames == 15 and image.size == (160, 120)
    sheet = render_motion(walk, tmp_path / "w.png", size=(160, 120), sheet_frames=6, progress=False)
    picture = cv2.imread(str(sheet))
    assert picture.shape == (2 * 120, 4 * 160, 3)
    with pytest.raises(ValueError, match=".mp4, .gif or .png"):
        render_motion(walk, tmp_path / "w.avi")
