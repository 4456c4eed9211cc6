"""The lifting network's training script (``scripts/train_lifter.py``): the strided training form
computes what the exported dilated form computes, the ONNX export matches torch, and training
windows stay inside their sequence with the transplanted errors where they belong."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

from videomocap.fitting import lifting  # noqa: E402


def trained_looking_model(seed: int = 0, blocks: int = 2):
    import train_lifter

    torch.manual_seed(seed)
    model = train_lifter.build_model(32, 0.25, lifting.N_FEATURES, 3 * lifting.N_KEYPOINTS, blocks)
    for module in model.modules():  # batch-norm statistics that are not the identity
        if isinstance(module, torch.nn.BatchNorm1d):
            module.running_mean.normal_(0, 0.3)
            module.running_var.uniform_(0.5, 2.0)
            module.weight.data.uniform_(0.5, 1.5)
            module.bias.data.normal_(0, 0.1)
    return model.eval()


CONFIG = {"channels": 32, "dropout": 0.25, "renders": "r", "minutes": 1, "lr": 1e-3, "batch": 8,
          "mocap_share": 0.5, "gaussian": 0.3, "bodies": 1, "seed": 0, "output": "o"}


def exported(tmp_path, model, val_pa: float = 1.0, **config) -> Path:
    """``model`` saved as a checkpoint (``CONFIG`` with ``config``) and exported by
    ``train_lifter.export``: the ONNX file's path."""
    import train_lifter

    checkpoint = tmp_path / "best.pt"
    torch.save({"model": model.state_dict(), "config": dict(CONFIG, **config), "val": {"pa_mm": val_pa}}, checkpoint)
    onnx = tmp_path / "lifter.onnx"
    assert train_lifter.export(checkpoint, onnx) == 0
    return onnx


@pytest.mark.parametrize("blocks, receptive_field", [(2, 27), (3, 81)])
def test_strided_training_form_equals_the_dilated_form_at_every_frame(blocks, receptive_field):
    model = trained_looking_model(blocks=blocks)
    assert model.receptive_field == receptive_field
    x = torch.randn(1, lifting.N_FEATURES, 40 + receptive_field - 1)
    with torch.no_grad():
        model.strided = False
        dilated = model(x)  # (1, 72, 40): one output per frame
        assert dilated.shape == (1, 72, 40)
        model.strided = True
        for t in (0, 17, 39):
            window = x[:, :, t : t + receptive_field]
            torch.testing.assert_close(model(window)[:, :, 0], dilated[:, :, t], atol=1e-5, rtol=1e-5)


def test_a_grown_model_computes_what_the_smaller_one_did_at_its_window_centre():
    import train_lifter

    small = trained_looking_model(2)
    grown = train_lifter.build_model(32, 0.25, lifting.N_FEATURES, 3 * lifting.N_KEYPOINTS, 3)
    assert train_lifter.grow_from(grown, small.state_dict()) == 1
    grown.eval()
    small.strided = grown.strided = False
    x = torch.randn(1, lifting.N_FEATURES, 30 + 80)
    with torch.no_grad():
        # the 81-frame window's centre is the 27-frame window's centre 27 frames in
        torch.testing.assert_close(grown(x), small(x)[:, :, 27:-27], atol=1e-6, rtol=1e-6)
    # the new block is a real block: once its last batch norm moves, the output moves
    with torch.no_grad():
        grown.point_bns[2].bias.fill_(0.5)
        assert (grown(x) - small(x)[:, :, 27:-27]).abs().max() > 1e-3
    # a checkpoint with layers the model lacks is an error, not a partial load
    with pytest.raises(ValueError, match="lacks"):
        train_lifter.grow_from(small, grown.state_dict())


def test_export_matches_torch_and_writes_its_sidecar(tmp_path):
    import onnxruntime as ort

    model = trained_looking_model(1)
    onnx = exported(tmp_path, model)
    sidecar = json.loads(onnx.with_suffix(".json").read_text())
    assert sidecar["input"]["shape"][1] == lifting.N_FEATURES and "CMU" in sidecar["training"]["data"]
    assert sidecar["receptive_field"] == 27 == lifting.receptive_field_of(onnx)
    rows = np.random.default_rng(0).normal(size=(33, lifting.N_FEATURES)).astype(np.float32)
    x = lifting.windows_padded(rows).T[None]
    got = ort.InferenceSession(str(onnx), providers=["CPUExecutionProvider"]).run(None, {"features": x})[0]
    model.strided = False
    with torch.no_grad():
        np.testing.assert_allclose(got, model(torch.from_numpy(x)).numpy(), atol=1e-4)
    # the runtime class reads it the same way: (T, 24, 3) per frame
    out = lifting.Lifter(onnx, flip=False)._run(rows)
    np.testing.assert_allclose(out, got[0].T.reshape(33, 24, 3), atol=1e-6)


def test_training_windows_stay_in_their_sequence_and_carry_the_donors_errors():
    import train_lifter

    rng = np.random.default_rng(0)

    def sequence(n: int, offset: float) -> dict:
        pixels = rng.uniform(200, 400, (n, 24, 2))
        detected = np.concatenate([pixels + offset, np.full((n, 24, 1), 0.9)], -1)
        landmarks = rng.normal(0, 0.3, (n, 24, 3)) + [0, 0, 3]
        return {"detected": detected, "pixels": pixels, "landmarks": landmarks,
                "intrinsics": np.array([500.0, 500.0, 320.0, 240.0])}

    renders = [sequence(10, 3.0), sequence(30, 3.0)]
    mocap = [{k: v for k, v in sequence(12, 0.0).items() if k != "detected"}]
    sampler = train_lifter.Sampler(renders, mocap, gaussian=0.0, rng=rng)
    windows, centres = sampler._pick(sampler.render, 500)
    starts, lengths = sampler.render["starts"], sampler.render["lengths"]
    for w, c in zip(windows, centres, strict=True):
        s = np.searchsorted(starts, c, side="right") - 1
        assert starts[s] <= w.min() and w.max() < starts[s] + lengths[s] and w[lifting.RECEPTIVE_FIELD // 2] == c
    # a donor's constant +3 px error, moved onto the mocap sequence in units of its height
    h_donor = train_lifter.height_px(sampler.render["pixels"])
    assert np.allclose(sampler.render["offset"][..., 0], 3.0 / h_donor[:, None])
    x, y = sampler.batch(64, render_share=0.5)
    assert x.shape == (64, lifting.N_FEATURES, lifting.RECEPTIVE_FIELD) and y.shape == (64, 24, 3)
    assert np.isfinite(x).all() and np.abs(y[:, lifting.PELVIS]).max() < 1e-6


def test_an_81_frame_export_runs_at_its_own_window_in_the_runtime(tmp_path):
    import onnxruntime as ort

    model = trained_looking_model(2, blocks=3)
    onnx = exported(tmp_path, model, blocks=3)
    sidecar = json.loads(onnx.with_suffix(".json").read_text())
    assert sidecar["receptive_field"] == 81 and sidecar["input"]["shape"][2] == "T + 80"
    assert "--blocks 3" in sidecar["training"]["command"]
    lifter = lifting.Lifter(onnx, flip=False)
    assert lifter.receptive_field == 81
    rows = np.random.default_rng(1).normal(size=(20, lifting.N_FEATURES)).astype(np.float32)
    x = lifting.windows_padded(rows, 81).T[None]
    model.strided = False
    with torch.no_grad():
        expected = model(torch.from_numpy(x)).numpy()[0].T.reshape(20, 24, 3)
    np.testing.assert_allclose(lifter._run(rows), expected, atol=1e-4)
    session = ort.InferenceSession(str(onnx), providers=["CPUExecutionProvider"])
    assert session.run(None, {"features": x})[0].shape == (1, 72, 20)


def test_the_sampler_cuts_windows_of_the_models_length():
    import train_lifter

    rng = np.random.default_rng(2)
    pixels = rng.uniform(200, 400, (50, 24, 2))
    render = {"detected": np.concatenate([pixels, np.full((50, 24, 1), 0.9)], -1), "pixels": pixels,
              "landmarks": rng.normal(0, 0.3, (50, 24, 3)) + [0, 0, 3],
              "intrinsics": np.array([500.0, 500.0, 320.0, 240.0])}
    mocap = [{k: v for k, v in render.items() if k != "detected"}]
    sampler = train_lifter.Sampler([render], mocap, gaussian=0.5, rng=rng, receptive_field=81)
    windows, centres = sampler._pick(sampler.render, 40)
    assert windows.shape == (40, 81) and (windows[:, 40] == centres).all()
    x, y = sampler.batch(16, render_share=0.5)
    assert x.shape == (16, lifting.N_FEATURES, 81) and np.isfinite(x).all()


def test_a_causal_run_targets_each_windows_last_frame_and_exports_as_the_live_lifter(tmp_path):
    import train_lifter

    rng = np.random.default_rng(3)
    pixels = rng.uniform(200, 400, (50, 24, 2))
    render = {"detected": np.concatenate([pixels, np.full((50, 24, 1), 0.9)], -1), "pixels": pixels,
              "landmarks": rng.normal(0, 0.3, (50, 24, 3)) + [0, 0, 3],
              "intrinsics": np.array([500.0, 500.0, 320.0, 240.0])}
    sampler = train_lifter.Sampler([render], [], gaussian=0.0, rng=rng, receptive_field=27, future=0)
    windows, targets = sampler._pick(sampler.render, 200)
    assert (windows[:, -1] == targets).all() and (np.diff(windows, axis=1) >= 0).all()
    lagged = train_lifter.Sampler([render], [], gaussian=0.0, rng=rng, receptive_field=27, future=3)
    windows, targets = lagged._pick(lagged.render, 200)
    inside = targets + 3 < 50
    assert (windows[inside, -4] == targets[inside]).all()
    model = trained_looking_model(4)
    onnx = exported(tmp_path, model, future=0)
    sidecar = json.loads(onnx.with_suffix(".json").read_text())
    assert sidecar["future_frames"] == 0 and "--future 0" in sidecar["training"]["command"]
    ahead = tmp_path / "ahead.pt"  # neither centred nor causal: it must not land on a shipped name
    torch.save({"model": model.state_dict(), "config": dict(CONFIG, future=4), "val": {"pa_mm": 1.0}}, ahead)
    with pytest.raises(SystemExit, match="--onnx"):
        train_lifter.export(ahead)
    lifter = lifting.Lifter(onnx, flip=False)
    assert lifter.future == 0
    rows = rng.normal(size=(12, lifting.N_FEATURES)).astype(np.float32)
    model.strided = False
    with torch.no_grad():  # frame t is the network on frames t-26 .. t, the start repeated
        x = np.concatenate([np.repeat(rows[:1], 26, 0), rows]).T[None]
        expected = model(torch.from_numpy(x)).numpy()[0].T.reshape(12, 24, 3)
    np.testing.assert_allclose(lifter._run(rows), expected, atol=1e-4)


def test_a_causal_export_writes_its_one_window_form_which_live_lifting_runs(tmp_path):
    """``export`` of a causal run also writes ``window_form``: the torch model's strided form on
    each window (an independent computation of the same answer), which ``OnlineLifter`` runs
    while its sidecar names the exported model, and not once the model changes."""
    import train_lifter

    model = trained_looking_model(5)
    onnx = exported(tmp_path, model, future=0)
    window = lifting.window_model_path(onnx)
    assert window == tmp_path / "lifter_window.onnx" and window.exists()
    sidecar = json.loads(window.with_suffix(".json").read_text())
    assert sidecar["receptive_field"] == 27 and sidecar["max_abs_difference_to_source"] < 1e-4
    rng = np.random.default_rng(5)
    kp = np.concatenate([rng.uniform(200, 440, (40, 24, 2)), rng.uniform(0.3, 1.0, (40, 24, 1))], -1)
    intrinsics = (500.0, 505.0, 320.0, 240.0)
    live = lifting.Lifter(onnx)
    online = lifting.OnlineLifter(live)
    assert online.strided is not None
    got = np.array([online.push(k, intrinsics) for k in kp])
    rows, _ = lifting.features(kp, intrinsics)
    model.strided = True
    with torch.no_grad():  # frame t: the strided torch model on frames t-26 .. t, flipped and not
        padded = np.concatenate([np.repeat(rows[:1], 26, 0), rows])
        for t in (0, 13, 39):
            frames = padded[t : t + 27]
            plain = model(torch.from_numpy(frames.T[None].copy())).numpy()[0, :, 0].reshape(24, 3)
            flipped = model(torch.from_numpy(lifting.mirrored(frames).T[None].copy())).numpy()[0, :, 0]
            expected = 0.5 * (plain + lifting.mirrored_output(flipped.reshape(24, 3)))
            np.testing.assert_allclose(got[t], expected, atol=1e-4)
    plain = lifting.OnlineLifter(live, strided=False)  # the dilated model on each window
    np.testing.assert_allclose(np.array([plain.push(k, intrinsics) for k in kp]), got, atol=1e-5)
    other = tmp_path / "other"
    other.mkdir()
    exported(other, trained_looking_model(6), future=0)  # the model trained again, its window form not made
    onnx.write_bytes((other / "lifter.onnx").read_bytes())
    assert lifting.OnlineLifter(lifting.Lifter(onnx)).strided is None
    with pytest.raises(SystemExit, match="not an export"):
        train_lifter.window_form(Path(__file__).resolve().parents[1] / "models" / "keypoints.onnx", tmp_path / "k.onnx")


def test_keypoint_dropout_takes_keypoints_away_as_occlusion_or_framing_would():
    import train_lifter

    rng = np.random.default_rng(3)
    pixels = rng.uniform(200, 400, (60, 24, 2))
    camera = np.array([500.0, 510.0, 320.0, 240.0])
    render = {"detected": np.concatenate([pixels, np.full((60, 24, 1), 0.9)], -1), "pixels": pixels,
              "landmarks": rng.normal(0, 0.3, (60, 24, 3)) + [0, 0, 3], "intrinsics": camera}
    mocap = [{k: v for k, v in render.items() if k != "detected"}]
    sampler = train_lifter.Sampler([render], mocap, gaussian=0.0, rng=rng, drop=1.0)
    rf = sampler.rf
    # per-frame normalisation then the identity camera = features() with the camera itself
    window = render["detected"][:rf][None]
    np.testing.assert_allclose(sampler._features(window, np.broadcast_to(camera, (1, rf, 4)))[0],
                               lifting.features(window[0], camera)[0], atol=1e-5)
    keep = sampler.keep_mask(400)
    assert keep.shape == (400, rf, 24) and set(np.unique(keep)) <= {0.0, 1.0}
    kinds = {"limb": 0, "framing": 0, "random": 0}
    for mask in keep:
        lost = np.flatnonzero((mask == 0).any(0))
        frames = np.flatnonzero((mask == 0).any(1))
        if any(set(lost) == set(limb) for limb in train_lifter.LIMBS) and (np.diff(frames) == 1).all():
            kinds["limb"] += 1  # one limb, for one unbroken stretch
        elif set(lost) in (set(train_lifter.BELOW_KNEES), set(train_lifter.BELOW_HIPS)) and len(frames) == rf:
            kinds["framing"] += 1  # the lower legs out of the frame throughout
        else:
            kinds["random"] += 1
            assert 0.02 < (mask == 0).mean() < 0.4
    assert all(80 < v < 190 for v in kinds.values()), kinds
    # every window of a batch lost keypoints: their confidence features are zero
    x, _ = sampler.batch(32, render_share=0.5)
    confidence = x[:, 2 * 24 : 3 * 24]  # (n, 24, rf)
    assert ((confidence == 0).reshape(32, -1).any(1)).all()
    plain = train_lifter.Sampler([render], mocap, gaussian=0.0, rng=rng)
    assert (plain.batch(32, render_share=1.0)[0][:, 2 * 24 : 3 * 24] > 0).all()


def test_an_exported_lifter_unfolds_back_into_a_trainable_network(tmp_path):
    """``--init models/lifter.onnx``: the export folds each batch norm into its convolution;
    unfolded, the network computes the ONNX model's answer in eval mode, and in training mode
    (batch statistics) on the batch it was unfolded with, and its provenance goes on."""
    import onnxruntime as ort
    import train_lifter

    model = trained_looking_model(3, blocks=2)
    onnx = exported(tmp_path, model, val_pa=7.0, output="runX")
    session = ort.InferenceSession(str(onnx), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(4)
    batch = rng.normal(size=(64, lifting.N_FEATURES, 27)).astype(np.float32)

    fresh = train_lifter.build_model(32, 0.0, lifting.N_FEATURES, 3 * lifting.N_KEYPOINTS, 2)
    origin = train_lifter.unfold_onnx(fresh, onnx, batch)
    sidecar = json.loads(onnx.with_suffix(".json").read_text())
    assert origin["val"]["pa_mm"] == 7.0 and origin["sha256"] == sidecar["sha256"]
    assert origin["command"] == sidecar["training"]["command"]
    rows = rng.normal(size=(40, lifting.N_FEATURES)).astype(np.float32)
    x = lifting.windows_padded(rows).T[None]
    expected = session.run(None, {"features": x})[0]
    fresh.eval()
    fresh.strided = False
    with torch.no_grad():
        np.testing.assert_allclose(fresh(torch.from_numpy(x)).numpy(), expected, atol=1e-4)
        fresh.strided = True
        fresh.train()  # batch statistics: those the running ones were taken from
        trained = fresh(torch.from_numpy(batch)).numpy()
    by_window = np.stack([session.run(None, {"features": w[None]})[0][0] for w in batch])
    np.testing.assert_allclose(trained, by_window, atol=1e-4)
    # a different, fresh model is not already the ONNX answer (the check above can fail)
    other = train_lifter.build_model(32, 0.0, lifting.N_FEATURES, 3 * lifting.N_KEYPOINTS, 2).eval()
    with torch.no_grad():
        assert np.abs(other(torch.from_numpy(batch)).numpy() - by_window).max() > 1e-2

    # a run that went on from the ONNX file names it, and the chain before it, in its sidecar
    origin["started_from"] = [{"checkpoint": "runW/best.pt"}]  # as if the exported run had gone on from one
    config = dict(CONFIG, init=str(onnx), output="runY", init_from=origin)
    chain = train_lifter.started_from(config)
    assert [c["checkpoint"] for c in chain] == ["runW/best.pt", str(onnx)]
    assert chain[1]["sha256"] == sidecar["sha256"]
