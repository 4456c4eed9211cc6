"""videomocap.detection: the shipped ONNX model and its sidecar, SimCC decoding, crop geometry,
detection on real photographs, tracking with re-detection, and the ``detect`` CLI."""

from __future__ import annotations

import hashlib
import json

import cv2
import numpy as np
import pytest

from videomocap import detection
from videomocap.body import KEYPOINT_NAMES
from videomocap.cli import main

MODEL = detection.MODEL_PATH
LIMBS = [KEYPOINT_NAMES.index(n) for n in KEYPOINT_NAMES[5:17]]


@pytest.fixture(scope="module")
def detector():
    if not MODEL.exists():
        pytest.fail(f"{MODEL} is not shipped")
    return detection.KeypointDetector(threads=1)


@pytest.fixture(scope="module")
def lsp(data_dir):
    """Five annotated real photographs (LSP test images of real/images_gt): (rgb, box, truth)."""
    folder = data_dir / "real" / "images_gt"
    doc = json.loads((folder / "annotations.json").read_text())
    images = {im["id"]: im for im in doc["images"]}
    out = []
    for ann in doc["annotations"][:40:8]:
        rgb = cv2.cvtColor(cv2.imread(str(folder / images[ann["image_id"]]["file_name"])), cv2.COLOR_BGR2RGB)
        x, y, w, h = ann["bbox"]
        truth = np.asarray(ann["keypoints"], float).reshape(-1, 3)
        out.append((rgb, (x, y, x + w, y + h), truth, images[ann["image_id"]]))
    return out


# ------------------------------------------------------------------- shipped model and sidecar


def test_shipped_onnx_matches_its_sidecar():
    import onnxruntime as ort

    sidecar = json.loads(MODEL.with_suffix(".json").read_text())
    assert hashlib.sha256(MODEL.read_bytes()).hexdigest() == sidecar["sha256"]
    assert sidecar["bytes"] == MODEL.stat().st_size < 20 * 2**20
    assert sidecar["joint_names"] == list(KEYPOINT_NAMES)
    session = ort.InferenceSession(str(MODEL), providers=["CPUExecutionProvider"])
    (inp,) = session.get_inputs()
    assert inp.name == sidecar["input"]["name"]
    assert inp.shape == sidecar["input"]["shape"]
    outputs = {o.name: o.shape for o in session.get_outputs()}
    assert outputs == sidecar["outputs"]
    height, width, k = sidecar["input"]["height"], sidecar["input"]["width"], len(KEYPOINT_NAMES)
    decoding = sidecar["decoding"]
    if decoding["method"] == "heatmap":  # one map per keypoint at the stated stride
        stride = decoding["stride"]
        assert outputs == {"heatmaps": [1, k, height // stride, width // stride]}
    else:  # bins = input pixels x split ratio
        split = decoding["split_ratio"]
        assert outputs == {"simcc_x": [1, k, width * split], "simcc_y": [1, k, height * split]}
    x = np.zeros(inp.shape, np.float32)
    assert all(np.isfinite(o).all() for o in session.run(None, {inp.name: x}))
    assert "research" in json.dumps(sidecar["training"]).lower()


# ------------------------------------------------------------------------------ decoding


@pytest.mark.parametrize("centre", [(100.3, 51.77), (7.49, 150.02), (120.0, 0.6)])
def test_decode_recovers_a_gaussian_peak_sub_pixel(centre):
    split = 2.0
    bins_x, bins_y = np.arange(256), np.arange(320)
    # logits of a Gaussian over bins centred at input pixel ``centre`` (bin = pixel * split)
    lx = -0.5 * ((bins_x - centre[0] * split) / 3.7) ** 2 + 5.0
    ly = -0.5 * ((bins_y - centre[1] * split) / 4.4) ** 2 - 2.0
    kp = detection.decode_simcc(np.stack([lx, lx]), np.stack([ly, ly]), split)
    assert kp.shape == (2, 3)
    np.testing.assert_allclose(kp[:, 0], centre[0], atol=1e-6)
    np.testing.assert_allclose(kp[:, 1], centre[1], atol=1e-6)
    assert (kp[:, 2] > 0.9).all()


@pytest.mark.parametrize("stride", [8, 4])
@pytest.mark.parametrize("centre", [(40.3, 77.7), (11.6, 12.1), (117.0, 148.9)])
def test_decode_recovers_a_gaussian_heatmap_peak_sub_pixel(centre, stride):
    h, w = 160 // stride, 128 // stride
    # a 2D Gaussian over cells; cell (i, j) is centred on input pixel (s j + (s-1)/2, s i + (s-1)/2),
    # its sigmas the same in input pixels (10.4, 13.6) at either stride
    c = (stride - 1) / 2
    cx, cy = (centre[0] - c) / stride, (centre[1] - c) / stride
    j, i = np.meshgrid(np.arange(w), np.arange(h))
    logits = -0.5 * (((j - cx) / (10.4 / stride)) ** 2 + ((i - cy) / (13.6 / stride)) ** 2) + 3.0
    kp = detection.decode_heatmaps(np.stack([logits, logits]), stride)
    np.testing.assert_allclose(kp[:, :2], [centre, centre], atol=1e-6)
    # the confidence: the probability of the cells whose centres lie within 16 input pixels of
    # the peak cell's, along x and along y
    prob = np.exp(logits - logits.max())
    prob /= prob.sum()
    peak_i, peak_j = np.unravel_index(prob.argmax(), prob.shape)
    near = (np.abs(i - peak_i) * stride <= 16) & (np.abs(j - peak_j) * stride <= 16)
    np.testing.assert_allclose(kp[:, 2], prob[near].sum(), rtol=1e-9)
    assert (kp[:, 2] > 0.5).all()
    flat = detection.decode_heatmaps(np.zeros((1, h, w)), stride)
    # argmax of a flat map is cell (0, 0): the cells within 16 px are a (16/s + 1)^2 corner
    assert flat[0, 2] == pytest.approx((16 // stride + 1) ** 2 / (h * w))


def test_decode_confidence_is_low_for_a_flat_distribution():
    rng = np.random.default_rng(0)
    kp = detection.decode_simcc(rng.normal(0, 0.01, (3, 256)), rng.normal(0, 0.01, (3, 320)), 2.0)
    assert (kp[:, 2] < 0.1).all()  # 17 of 256 / 320 bins near the peak: mass ~0.06


# ------------------------------------------------------------------------------ geometry


def test_roi_affine_maps_the_region_edges_onto_the_input_edges():
    centre, size = np.array([60.0, 120.0]), np.array([150.0, 187.5])
    m = detection.roi_affine(centre, size, (160, 128))
    # pixel (0, 0) is the centre of the top-left pixel: the input spans -0.5 .. W - 0.5
    corners = np.array([[60 - 75, 120 - 93.75, 1.0], [60 + 75, 120 + 93.75, 1.0], [60, 120, 1.0]])
    np.testing.assert_allclose(corners @ m.T, [[-0.5, -0.5], [127.5, 159.5], [63.5, 79.5]], atol=1e-9)
    inv = detection.invert_affine(m)
    pts = np.random.default_rng(1).uniform(0, 200, (10, 2))
    back = (pts @ m[:, :2].T + m[:, 2]) @ inv[:, :2].T + inv[:, 2]
    np.testing.assert_allclose(back, pts, atol=1e-9)


def test_roi_affine_rotation_agrees_with_opencv():
    centre, size = np.array([80.0, 90.0]), np.array([128.0, 160.0])
    m = detection.roi_affine(centre, size, (160, 128), rotation_deg=30.0)
    ref = cv2.getRotationMatrix2D((80.0, 90.0), 30.0, 1.0)  # OpenCV: counter-clockwise, same centre
    ref[:, 2] += np.array([63.5, 79.5]) - centre
    np.testing.assert_allclose(m, ref, atol=1e-9)


@pytest.mark.parametrize("zoom, degrees", [(1.3, 0.0), (0.9, 0.0), (1.1, 12.0), (1.0, -25.0)])
def test_a_views_heatmap_resampled_onto_the_region_agrees_with_opencv(zoom, degrees):
    """``resampled_onto`` against OpenCV's bilinear warp of the view's heatmap, written here in
    cell coordinates: cell (j, i) of the region is input pixel ``s j + (s - 1) / 2`` (and the same
    for i); the view's cell is found through the two regions' ``roi_affine``s."""
    stride, input_hw = 4, (160, 128)
    centre, size = np.array([210.0, 140.0]), np.array([128.0, 160.0]) * 1.7
    base = detection.roi_affine(centre, size, input_hw)
    view = detection.roi_affine(centre, size * zoom, input_hw, degrees)
    affine = view @ np.vstack([detection.invert_affine(base), [0, 0, 1]])
    rng = np.random.default_rng(3)
    prob = np.stack([cv2.GaussianBlur(rng.random((40, 32)), (0, 0), 2.0) for _ in range(3)])  # smooth, like heatmaps
    prob /= prob.sum(axis=(1, 2), keepdims=True)
    got = detection.resampled_onto(prob, affine, stride)
    to_input = np.array([[stride, 0, (stride - 1) / 2], [0, stride, (stride - 1) / 2], [0, 0, 1.0]])
    cells = np.linalg.inv(to_input) @ np.vstack([affine, [0, 0, 1]]) @ to_input  # region cell -> view cell
    for k in range(3):
        ref = cv2.warpAffine(prob[k], cells[:2], (32, 40), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=0.0) / zoom**2
        # OpenCV quantises the interpolation weights to 1/32: up to 1/64 of a step between two
        # cells (at the view's edge, of the whole value against the zero outside)
        np.testing.assert_allclose(got[k], ref, atol=prob[k].max() / 40)
        inner = ref > 0
        assert np.abs(got[k] - ref)[inner].mean() < 2e-3 * prob[k].max()
    # a sharp peak of the view lands, decoded, on the region's input pixel it maps to
    u_view = np.array([70.0, 61.0])
    u_region = detection.invert_affine(affine) @ np.r_[u_view, 1.0]
    j, i = np.meshgrid(np.arange(32), np.arange(40))
    c = (stride - 1) / 2
    peak = np.exp(-0.5 * (((stride * j + c - u_view[0]) / 6) ** 2 + ((stride * i + c - u_view[1]) / 6) ** 2))
    decoded = detection.heatmap_peaks(detection.resampled_onto((peak / peak.sum())[None], affine, stride), stride)
    np.testing.assert_allclose(decoded[0, :2], u_region, atol=0.5)


def test_test_time_views_on_a_real_photo(detector, lsp):
    """The identity view is the single pass; the photo views move the keypoints of a real person
    a little (a few pixels, not to another place) and keep them near the truth."""
    rgb, box, truth, _image = lsp[1]
    centre, size = detection.roi_from_box(box, detector.aspect, 1.25)
    single = detector.infer(rgb, centre, size)
    np.testing.assert_array_equal(detector.infer(rgb, centre, size, views=((1.0, 0.0),)), single)
    viewed = detector.infer(rgb, centre, size, views=detection.PHOTO_VIEWS)
    assert len(detection.PHOTO_VIEWS) > 1
    scale = max(box[2] - box[0], box[3] - box[1])
    # truth in LSP order: right_ankle..left_ankle, wrists..shoulders: shoulders and hips by name
    pairs = {"right_hip": 2, "left_hip": 3, "right_shoulder": 8, "left_shoulder": 9}
    errors = [np.linalg.norm(viewed[KEYPOINT_NAMES.index(n), :2] - truth[j, :2]) / scale for n, j in pairs.items()]
    assert np.median(errors) < 0.15, errors
    moved = np.linalg.norm(viewed[LIMBS, :2] - single[LIMBS, :2], axis=1)
    assert 0 < np.median(moved) < 0.05 * scale


def test_roi_from_box_keeps_the_input_aspect():
    centre, size = detection.roi_from_box((10, 20, 110, 220), aspect=0.8, scale=1.25)
    np.testing.assert_allclose(centre, [60, 120])
    np.testing.assert_allclose(size, [160 * 1.25, 200 * 1.25])


# ------------------------------------------------------------------------- real photographs


def _inside(points: np.ndarray, box, grow: float = 1.2) -> np.ndarray:
    x0, y0, x1, y1 = box
    cx, cy, w, h = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) * grow, (y1 - y0) * grow
    return (np.abs(points[:, 0] - cx) <= w / 2) & (np.abs(points[:, 1] - cy) <= h / 2)


def test_detect_on_real_photos_finds_the_person(detector, lsp):
    shares = []
    for rgb, box, _truth, _image in lsp:
        big = cv2.resize(rgb, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC)
        kp = detector.detect(big)
        assert kp.shape == (len(KEYPOINT_NAMES), 3)
        assert ((kp[:, 2] >= 0) & (kp[:, 2] <= 1)).all()
        shares.append(_inside(kp[LIMBS, :2] / 2.0, box).mean())
    # the limb points land on the annotated person, not elsewhere in the photo
    assert np.mean(shares) >= 0.8, shares


def test_detect_with_a_box_is_near_the_truth(detector, lsp):
    errors = []
    for rgb, box, truth, _image in lsp:
        kp = detector.detect(rgb, roi=box)
        scale = max(box[2] - box[0], box[3] - box[1])
        # truth in LSP order: right_ankle..left_ankle, wrists..shoulders: compare shoulders/hips by name
        pairs = {"right_hip": 2, "left_hip": 3, "right_shoulder": 8, "left_shoulder": 9}
        for name, j in pairs.items():
            errors.append(np.linalg.norm(kp[KEYPOINT_NAMES.index(name), :2] - truth[j, :2]) / scale)
    assert np.median(errors) < 0.15, errors


def test_input_must_be_rgb_uint8(detector):
    with pytest.raises(ValueError, match="uint8"):
        detector.detect(np.zeros((50, 50, 3), np.float32))


def test_missing_model_is_named():
    with pytest.raises(FileNotFoundError, match="nope.onnx"):
        detection.KeypointDetector("nope.onnx")


# ------------------------------------------------------------------------------ tracking


@pytest.mark.parametrize("height,width", [(720, 1280), (480, 640), (1080, 1920), (640, 360)])
def test_search_windows_tile_the_frame_at_each_scale(height, width):
    aspect = 128 / 160
    scales = (1.0, 0.6, 0.4)
    windows = detection.search_windows(height, width, aspect, scales)
    (cx, cy), (w0, h0) = windows[0]  # the frame letterboxed: all of it in one region
    assert cx - w0 / 2 <= 0 and cx + w0 / 2 >= width and cy - h0 / 2 <= 0 and cy + h0 / 2 >= height
    ys, xs = np.mgrid[0:height:7, 0:width:7]
    points = np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], axis=1)
    for fraction in scales:
        size = np.array([height * fraction * aspect, height * fraction])
        mine = [(c, s) for c, s in windows[1:] if np.allclose(s, size)]
        if fraction == 1.0 and width <= size[0] * 1.2:
            assert not mine  # the letterboxed pass is that window
            continue
        assert mine
        covered = np.zeros(len(points), bool)
        for c, s in mine:
            assert (c - s / 2 >= -1e-6).all() and (c + s / 2 <= np.array([width, height]) + 1e-6).all()
            covered |= (np.abs(points - c) <= s / 2).all(axis=1)
            # half overlapping: a neighbour's centre is at most half a window away
            others = [o for o, _ in mine if not np.allclose(o, c)]
            if others:
                gaps = np.abs(np.array(others) - c)
                assert (gaps <= s / 2 + 1e-6).all(axis=1).any()
        assert covered.all(), fraction


def _person_crop(rgb: np.ndarray, box, grow: float = 1.25) -> np.ndarray:
    x0, y0, x1, y1 = box
    cx, cy, w, h = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) * grow, (y1 - y0) * grow
    a, b = int(max(0, cx - w / 2)), int(max(0, cy - h / 2))
    return rgb[b:int(min(rgb.shape[0], cy + h / 2)), a:int(min(rgb.shape[1], cx + w / 2))]


def test_whole_frame_search_finds_a_person_a_quarter_of_the_frame_high(detector, lsp, data_dir):
    """A real photographed person (the box grown 1.25x), 180 px high, in a 1280x720 frame of a
    person-free photo: the windows at half the frame's height (``search_scales``) bring them
    to 80 of the network's 160 input rows; the frame-height windows alone see them at 40."""
    assert 0.5 in detector.search_scales
    background = cv2.cvtColor(cv2.imread(str(data_dir / "backgrounds" / "bg_0001.jpg")), cv2.COLOR_BGR2RGB)
    background = cv2.resize(background, (1280, 720), interpolation=cv2.INTER_CUBIC)
    shares = []
    for rgb, box, _truth, _image in lsp:
        crop = _person_crop(rgb, box)
        scale = 180 / crop.shape[0]
        crop = cv2.resize(crop, (int(crop.shape[1] * scale), 180), interpolation=cv2.INTER_AREA)
        frame = background.copy()
        frame[450:630, 900:900 + crop.shape[1]] = crop
        kp = detector.detect(frame)
        shares.append(_inside(kp[LIMBS, :2], (900, 450, 900 + crop.shape[1], 630), grow=1.0).mean())
    assert np.mean(shares) >= 0.8, shares


def test_photo_filled_by_its_person_keeps_the_search_pass_and_a_small_person_is_refined(detector, lsp, data_dir):
    """``detect(photo)``: a person who fills the photo (a real LSP person, the box grown 1.25x)
    is answered by one of the whole-image search's own passes, not re-framed by the passes on
    its box; the same person small in a large frame gets those passes (``find_person``)."""
    rgb, box, _truth, _image = lsp[0]
    crop = np.ascontiguousarray(_person_crop(rgb, box))
    h, w = crop.shape[:2]
    views = detection.PHOTO_VIEWS
    finds = [detector.infer(crop, c, s, views=views) for c, s in detection.search_windows(h, w, detector.aspect,
                                                                                            detector.search_scales)]
    kp = detector.detect(crop)
    assert any(np.array_equal(kp, f) for f in finds)
    x0, y0, x1, y1 = detection.box_from_keypoints(kp)
    assert max((x1 - x0) / w, (y1 - y0) / h) >= detection.PHOTO_FILLS
    background = cv2.cvtColor(cv2.imread(str(data_dir / "backgrounds" / "bg_0001.jpg")), cv2.COLOR_BGR2RGB)
    frame = cv2.resize(background, (1280, 720), interpolation=cv2.INTER_CUBIC)
    small = cv2.resize(crop, (int(w * 180 / h), 180), interpolation=cv2.INTER_AREA)
    frame[450:630, 900:900 + small.shape[1]] = small
    np.testing.assert_array_equal(detector.detect(frame), detector.find_person(frame, views=views))


def test_tracker_redetects_after_the_person_is_lost(detector, lsp):
    rgb, box, _truth, _image = lsp[0]
    person = cv2.resize(rgb, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC)
    box = tuple(2.0 * v for v in box)
    h, w = person.shape[:2]
    canvas = np.full((h + 40, 3 * w, 3), 128, np.uint8)

    def frame(x: int) -> np.ndarray:
        out = canvas.copy()
        out[20:20 + h, x:x + w] = person
        return out

    tracker = detection.PersonTracker(detector)
    kp = tracker.update(frame(0))
    assert tracker.box is not None and tracker.redetections == 1
    for _ in range(2):  # tracking: the region follows, no whole-frame search
        kp = tracker.update(frame(0))
    assert tracker.redetections == 1
    shifted = (box[0] + 0, box[1] + 20, box[2] + 0, box[3] + 20)
    assert _inside(kp[LIMBS, :2], shifted).mean() >= 0.75
    blank = np.full_like(canvas, 128)
    tracker.update(blank)  # the person is gone: low score, a search, no box to follow
    assert tracker.redetections == 2 and tracker.box is None
    kp = tracker.update(frame(2 * w))  # back, elsewhere: found again by the whole-frame search
    assert tracker.redetections == 3
    moved = (box[0] + 2 * w, box[1] + 20, box[2] + 2 * w, box[3] + 20)
    assert _inside(kp[LIMBS, :2], moved).mean() >= 0.75


def test_tracker_searches_every_scale_only_every_few_frames_while_nobody_is_there(detector):
    scales_before = detector.search_scales
    detector.search_scales = (1.0, 0.5)
    searched = []
    real_find_person = detector.find_person

    def recording(rgb, scales=None, **options):
        searched.append(scales)
        return real_find_person(rgb, scales, **options)

    detector.find_person = recording
    try:
        tracker = detection.PersonTracker(detector, full_search_every=3)
        blank = np.full((480, 640, 3), 128, np.uint8)
        for _ in range(7):
            tracker.update(blank)
    finally:
        del detector.find_person
        detector.search_scales = scales_before
    assert tracker.box is None and tracker.redetections == 7
    assert searched == [None, (1.0,), (1.0,), None, (1.0,), (1.0,), None]  # None: all search_scales


def _two_people(lsp):
    """A grey frame with two real photographed persons side by side (LSP test photographs, each
    scaled to 300 px high), and their boxes in it."""
    parts, boxes, x = [], [], 40
    for rgb, (x0, y0, x1, y1), _truth, _image in lsp[:2]:
        scale = 300 / rgb.shape[0]
        parts.append(cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC))
        boxes.append((x + x0 * scale, 40 + y0 * scale, x + x1 * scale, 40 + y1 * scale))
        x += parts[-1].shape[1] + 60
    canvas = np.full((380, x, 3), 128, np.uint8)
    x = 40
    for part in parts:
        canvas[40:40 + part.shape[0], x:x + part.shape[1]] = part
        x += part.shape[1] + 60
    return canvas, boxes


def test_tracker_follows_the_person_in_the_box_it_is_given_and_finds_them_again(detector, lsp):
    frame, boxes = _two_people(lsp)
    chosen = detection.PersonTracker(detector).update(frame)  # no box: the most confident person
    default = int(np.argmax([_inside(chosen[LIMBS, :2], b).mean() for b in boxes]))
    other = 1 - default  # the person the whole-frame search does not choose by itself
    assert _inside(chosen[LIMBS, :2], boxes[default]).mean() >= 0.75
    tracker = detection.PersonTracker(detector, box=boxes[other])
    for _ in range(3):
        kp = tracker.update(frame)
        assert _inside(kp[LIMBS, :2], boxes[other]).mean() >= 0.75
    tracker.update(np.full_like(frame, 128))  # both gone: lost
    assert tracker.box is None and tracker.last_seen is not None
    kp = tracker.update(frame)  # both back: the search prefers the one last seen
    assert _inside(kp[LIMBS, :2], boxes[other]).mean() >= 0.75
    # last seen out of the frame beyond the other person, farther than NEAR_REACH of their
    # heights from both: no evidence for either (the nearer is the other), so the most
    # confident person, as with no one last seen
    x0, y0, x1, y1 = boxes[other]
    shift = (detection.NEAR_REACH + 0.1) * (y1 - y0) + abs(boxes[other][0] - boxes[default][0])
    shift *= 1 if x0 > boxes[default][0] else -1
    kp = detector.find_person(frame, near=(x0 + shift, y0, x1 + shift, y1))
    assert _inside(kp[LIMBS, :2], boxes[default]).mean() >= 0.75
    detector.follow(boxes[other])  # the same through the detector's own tracker (capture's path)
    kp = detector.track(frame)
    assert _inside(kp[LIMBS, :2], boxes[other]).mean() >= 0.75
    with pytest.raises(ValueError, match="x0 < x1"):
        detection.PersonTracker(detector, box=(10, 10, 5, 20))


# ------------------------------------------------------------------------------------- CLI


def test_cli_detect_folder_writes_kp_json_and_overlay(tmp_path, lsp):
    folder = tmp_path / "photos"
    folder.mkdir()
    for i, (rgb, *_rest) in enumerate(lsp[:3]):
        cv2.imwrite(str(folder / f"p{i}.jpg"), cv2.cvtColor(cv2.resize(rgb, None, fx=2, fy=2), cv2.COLOR_RGB2BGR))
    out, overlay = tmp_path / "kp.json", tmp_path / "over.mp4"
    assert main(["detect", str(folder), "-o", str(out), "--overlay", str(overlay), "--threads", "1"]) == 0
    doc = json.loads(out.read_text())
    assert doc["joint_names"] == list(KEYPOINT_NAMES)
    assert [f["image"] for f in doc["frames"]] == ["p0.jpg", "p1.jpg", "p2.jpg"]
    assert [f["index"] for f in doc["frames"]] == [0, 1, 2]
    for f, (rgb, *_rest) in zip(doc["frames"], lsp, strict=False):
        kp = np.asarray(f["keypoints"])
        assert kp.shape == (len(KEYPOINT_NAMES), 3)
        h, w = 2 * rgb.shape[0], 2 * rgb.shape[1]
        assert (np.median(kp[LIMBS, 0]) < w) and (np.median(kp[LIMBS, 1]) < h)
    cap = cv2.VideoCapture(str(overlay))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 3


def test_cli_detect_video(tmp_path, lsp):
    rgb = cv2.resize(lsp[1][0], (256, 256))
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (256, 256))
    for _ in range(4):
        writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    writer.release()
    out = tmp_path / "kp.json"
    assert main(["detect", str(video), "-o", str(out), "--threads", "1"]) == 0
    doc = json.loads(out.read_text())
    assert [f["index"] for f in doc["frames"]] == [0, 1, 2, 3]
    assert all(f["image"] is None for f in doc["frames"])
    # the same picture four times: once tracked (frame 1 on), the limbs stay put (median
    # within 10% of the frame; the first frame comes from the whole-frame search)
    limbs = np.stack([np.asarray(f["keypoints"])[LIMBS, :2] for f in doc["frames"]])
    assert np.median(np.linalg.norm(limbs[1:] - limbs[1], axis=2), axis=1).max() < 0.1 * 256


def test_cli_detect_person_box_needs_a_video(tmp_path, lsp, capsys):
    folder = tmp_path / "photos"
    folder.mkdir()
    cv2.imwrite(str(folder / "a.jpg"), cv2.cvtColor(lsp[0][0], cv2.COLOR_RGB2BGR))
    assert main(["detect", str(folder), "-o", str(tmp_path / "kp.json"), "--person", "1,2,3"]) == 2
    assert "X0,Y0,X1,Y1" in capsys.readouterr().err
    assert main(["detect", str(folder), "-o", str(tmp_path / "kp.json"), "--person", "5,5,50,90"]) == 2
    assert "not in a folder of photos" in capsys.readouterr().err
    assert not (tmp_path / "kp.json").exists()


def test_cli_detect_bad_overlay_is_a_usage_error(tmp_path, capsys):
    assert main(["detect", str(tmp_path), "-o", str(tmp_path / "k.json"), "--overlay", "x.gif"]) == 2
    assert "--overlay" in capsys.readouterr().err


def test_cli_detect_missing_input(tmp_path, capsys):
    assert main(["detect", str(tmp_path / "none.mp4"), "-o", str(tmp_path / "k.json")]) == 1
    assert "none.mp4" in capsys.readouterr().err


def test_flip_test_is_mirror_symmetric(detector, lsp):
    # with flip averaging, the mirrored photo gives the mirrored keypoints (names swapped)
    rgb, box, _truth, _image = lsp[2]
    w = rgb.shape[1]
    kp = detector.detect(rgb, roi=box)
    mirrored_box = (w - 1 - box[2], box[1], w - 1 - box[0], box[3])
    km = detector.detect(np.ascontiguousarray(rgb[:, ::-1]), roi=mirrored_box)[detection.FLIP_INDEX]
    km[:, 0] = w - 1 - km[:, 0]
    np.testing.assert_allclose(km, kp, atol=0.02)
