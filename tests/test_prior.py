"""The motion prior: gradients, batching, likelihood ordering, denoising, causality, files, CLI.

Measured against the real shipped model and real CMU clips of a val subject (03), which the
shipped prior never saw (its sidecar lists the clips it was built from).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from videomocap import cli
from videomocap.metrics import metric_positions, mpjpe
from videomocap.prior import (
    MotionPrior,
    OnlineDenoiser,
    clip_statistics,
    default_prior_path,
    denoise,
    denoise_online,
    load_default,
    noise,
)
from videomocap.prior.baselines import butterworth, one_euro
from videomocap.prior.build import list_clips
from videomocap.prior.features import FeatureMap
from videomocap.skeleton import Motion, load_amc, load_asf

VAL_SUBJECTS = {"03", "17", "29"}


@pytest.fixture(scope="module")
def prior() -> MotionPrior:
    return load_default()


@pytest.fixture(scope="module")
def clip(cmu_dir) -> Motion:
    skeleton = load_asf(cmu_dir / "03" / "03.asf.gz")
    return load_amc(cmu_dir / "03" / "03_03.amc.gz", skeleton)[:600]


@pytest.fixture(scope="module")
def bound(prior, clip):
    return prior.bind(clip.skeleton)


def _error_mm(motion_dofs: np.ndarray, clip: Motion) -> float:
    s = clip.skeleton
    return 1000 * mpjpe(metric_positions(s, motion_dofs), metric_positions(s, clip.dofs))


# ---------------------------------------------------------------------- the file


def test_model_loads_without_pickle_and_matches_its_sidecar(prior):
    path = default_prior_path()
    with np.load(path, allow_pickle=False) as data:
        assert all(data[key].dtype != object for key in data.files)
    sidecar = json.loads(path.with_suffix(".json").read_text())
    import hashlib

    assert sidecar["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert os.path.getsize(path) < 5_000_000
    subjects = {c["clip"].split("_")[0] for c in sidecar["clips"]}
    assert subjects and not subjects & VAL_SUBJECTS, "the shipped prior must be built from the train split"
    assert sidecar["frames_used"] == sum(c["frames"] for c in sidecar["clips"])
    assert "mocap.cs.cmu.edu" in sidecar["licence"] and "NSF EIA-0196217" in sidecar["licence"]
    assert sidecar["command"] and "measured" in sidecar


def test_save_load_round_trip(prior, tmp_path):
    path = tmp_path / "p.npz"
    prior.save(path)
    again = MotionPrior.load(path)
    assert again.joints == prior.joints
    np.testing.assert_array_equal(again.basis, prior.basis)
    again.save(tmp_path / "q.npz")
    assert (tmp_path / "q.npz").read_bytes() == path.read_bytes()  # reproducible bytes, same sha256
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    from videomocap.errors import FormatError

    with pytest.raises(FormatError):
        MotionPrior.load(tmp_path / "bad.npz")


# ---------------------------------------------------------------------- NLL and gradients


def _finite_difference(function, dofs: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    out = np.zeros_like(dofs)
    flat = dofs.reshape(-1)
    grad = out.reshape(-1)
    for i in range(flat.size):
        plus, minus = flat.copy(), flat.copy()
        plus[i] += eps
        minus[i] -= eps
        grad[i] = (function(plus.reshape(dofs.shape)) - function(minus.reshape(dofs.shape))) / (2 * eps)
    return out


def test_pose_gradient_matches_finite_differences(bound, clip):
    dofs = clip.dofs[[10, 300]].copy()
    # Push a few dofs past their ASF limits so the limit penalty is exercised too.
    limited = np.flatnonzero(np.isfinite(clip.skeleton.limits[:, 1]))[:4]
    dofs[1, limited] = clip.skeleton.limits[limited, 1] + 0.2
    nll, grad = bound.pose_nll(dofs)
    numeric = _finite_difference(lambda d: bound.pose_nll(d, gradient=False)[0].sum(), dofs)
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-4 * np.abs(numeric).max())


def test_window_gradient_matches_finite_differences(bound, clip):
    dofs = np.stack([clip.dofs[100:104], clip.dofs[400:404]])
    dofs = dofs + np.random.default_rng(0).normal(0, 0.02, dofs.shape)
    nll, grad = bound.window_nll(dofs, fps=120)
    numeric = _finite_difference(lambda d: bound.window_nll(d, fps=120, gradient=False)[0].sum(), dofs)
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-4 * np.abs(numeric).max())


def test_batched_equals_looped(bound, clip):
    poses = clip.dofs[::50]
    nll, grad = bound.pose_nll(poses)
    for n, pose in enumerate(poses):
        one, one_grad = bound.pose_nll(pose[None])
        np.testing.assert_allclose(one[0], nll[n], rtol=1e-12)
        np.testing.assert_allclose(one_grad[0], grad[n], rtol=1e-10, atol=1e-12)
    # Past the internal chunk size (256 poses) too.
    many = clip.dofs[:600]
    chunked_nll, chunked_grad = bound.pose_nll(many)
    for n in (0, 255, 256, 599):
        one, one_grad = bound.pose_nll(many[n : n + 1])
        np.testing.assert_allclose(chunked_nll[n], one[0], rtol=1e-12)
        np.testing.assert_allclose(chunked_grad[n], one_grad[0], rtol=1e-10, atol=1e-12)
    long_run = np.stack([clip.dofs[s : s + 5] for s in range(0, 480, 4)])  # 120 windows: chunked
    chunked, _ = bound.window_nll(long_run, 120)
    for n in (0, 60, 119):
        np.testing.assert_allclose(chunked[n], bound.window_nll(long_run[n : n + 1], 120)[0][0], rtol=1e-12)
    windows = np.stack([clip.dofs[s : s + 5] for s in range(0, 500, 100)])
    wnll, wgrad = bound.window_nll(windows, 120)
    for n, window in enumerate(windows):
        one, one_grad = bound.window_nll(window[None], 120)
        np.testing.assert_allclose(one[0], wnll[n], rtol=1e-12)
        np.testing.assert_allclose(one_grad[0], wgrad[n], rtol=1e-10, atol=1e-12)


def test_nll_lower_for_real_held_out_poses_than_noisy_or_random(bound, clip):
    rng = np.random.default_rng(0)
    real = clip.dofs[::10]
    noisy, _ = noise.gaussian(clip.skeleton, real, rng, std_deg=5.0)
    limits = clip.skeleton.limits
    random = rng.uniform(
        np.nan_to_num(limits[:, 0], neginf=-np.pi), np.nan_to_num(limits[:, 1], posinf=np.pi), real.shape
    )
    random[:, :6] = real[:, :6]
    nll_real = bound.pose_nll(real, gradient=False)[0]
    assert np.mean(nll_real < bound.pose_nll(noisy, gradient=False)[0]) > 0.9
    assert np.all(nll_real < bound.pose_nll(random, gradient=False)[0])
    # Motion: jitter costs in windows even where poses stay plausible.
    smooth = np.stack([clip.dofs[s : s + 5] for s in range(0, 500, 50)])
    jittered = smooth + rng.normal(0, np.radians(2.0), smooth.shape)
    assert np.all(bound.window_nll(smooth, 120, gradient=False)[0] < bound.window_nll(jittered, 120, gradient=False)[0])


def test_independent_of_bone_lengths_and_heading(prior, clip):
    skeleton = clip.skeleton
    taller = skeleton.scaled(1.3)
    dofs = clip.dofs[::60].copy()
    scaled = dofs.copy()
    scaled[:, :3] = (dofs[:, :3] + skeleton.root_position) * 1.3 - taller.root_position
    a = prior.bind(skeleton).pose_nll(dofs)[0]
    b = prior.bind(taller).pose_nll(scaled)[0]
    np.testing.assert_allclose(a, b, rtol=1e-10)
    np.testing.assert_allclose(
        FeatureMap.for_skeleton(skeleton, prior.joints).features(dofs),
        FeatureMap.for_skeleton(taller, prior.joints).features(scaled),
        atol=1e-12,
    )
    turned = dofs.copy()
    turned[:, 4] += 1.0  # root ry: heading
    np.testing.assert_allclose(prior.bind(skeleton).pose_nll(turned)[0], a, rtol=1e-10)


def test_feature_round_trip_on_real_dofs(bound, clip):
    features = bound.features.features(clip.dofs)
    np.testing.assert_allclose(bound.features.to_dofs(features, reference=clip.dofs), clip.dofs, atol=1e-9)


# ---------------------------------------------------------------------- denoising


def test_offline_denoiser_reduces_error_and_beats_the_baselines(prior, clip):
    noisy, _ = noise.gaussian(clip.skeleton, clip.dofs, np.random.default_rng(0))
    before = _error_mm(noisy, clip)
    after = _error_mm(denoise(Motion(clip.skeleton, noisy, 120), prior).dofs, clip)
    assert after < 0.4 * before
    assert after < _error_mm(butterworth(noisy, 120), clip)
    assert after < _error_mm(one_euro(noisy, 120), clip)


def test_online_denoiser_reduces_error(prior, clip):
    noisy, _ = noise.gaussian(clip.skeleton, clip.dofs, np.random.default_rng(1))
    clean = denoise_online(Motion(clip.skeleton, noisy, 120), prior)
    assert clean.n_frames == clip.n_frames
    assert _error_mm(clean.dofs, clip) < 0.6 * _error_mm(noisy, clip)


def test_spikes_are_rejected(prior, clip):
    spiky, _ = noise.spikes(clip.skeleton, clip.dofs, np.random.default_rng(2), rate=0.03)
    assert _error_mm(denoise(Motion(clip.skeleton, spiky, 120), prior).dofs, clip) < 0.5 * _error_mm(spiky, clip)


def test_missing_frames_and_joints_are_filled(prior, clip):
    rng = np.random.default_rng(3)
    holes, confidence = noise.dropped(clip.skeleton, clip.dofs, rng, rate=0.03)
    holes, confidence = noise.occluded(clip.skeleton, holes, rng, rate=0.01)
    assert np.isnan(holes).any(axis=1).mean() > 0.1
    for clean in (
        denoise(Motion(clip.skeleton, holes, 120), prior, confidence=confidence),
        denoise_online(Motion(clip.skeleton, holes, 120), prior, confidence=confidence),
    ):
        assert np.all(np.isfinite(clean.dofs))
        gaps = np.isnan(holes).any(axis=1)
        truth = metric_positions(clip.skeleton, clip.dofs)
        assert 1000 * mpjpe(metric_positions(clip.skeleton, clean.dofs)[gaps], truth[gaps]) < 40.0


def test_online_is_causal_with_its_lag(prior, clip):
    skeleton, lag, cut = clip.skeleton, 6, 200
    noisy, _ = noise.gaussian(skeleton, clip.dofs[:260], np.random.default_rng(4))
    changed = noisy.copy()
    changed[cut + 1 :] += np.random.default_rng(5).normal(0, 0.5, changed[cut + 1 :].shape)
    changed[cut + 10 : cut + 20] = np.nan
    outputs = []
    for frames in (noisy, changed):
        denoiser = OnlineDenoiser(skeleton, 120, prior, lag=lag)
        out = [denoiser.push(frame) for frame in frames]
        assert all(o is None for o in out[:lag]) and all(o is not None for o in out[lag:])
        out = out[lag:] + denoiser.flush()
        assert len(out) == len(frames)
        outputs.append(np.array(out))
    # Output t is emitted after frame t + lag: frames up to cut - lag saw identical input.
    np.testing.assert_array_equal(outputs[0][: cut - lag + 1], outputs[1][: cut - lag + 1])
    assert not np.allclose(outputs[0][cut + 1 :], outputs[1][cut + 1 :])


# ---------------------------------------------------------------------- building


def test_statistics_add_and_subtract(cmu_dir):
    skeleton = load_asf(cmu_dir / "03" / "03.asf.gz")
    a = load_amc(cmu_dir / "03" / "03_01.amc.gz", skeleton)[:300]
    b = load_amc(cmu_dir / "03" / "03_02.amc.gz", skeleton)[:200]
    both = clip_statistics(Motion(skeleton, np.concatenate([a.dofs, b.dofs])), "ab")
    summed = clip_statistics(a, "a") + clip_statistics(b, "b")
    assert summed.n == 500 and [c[0] for c in summed.clips] == ["a", "b"]
    np.testing.assert_allclose(summed.sum_xx, both.sum_xx, rtol=1e-10, atol=1e-9)
    assert summed.n_accel == both.n_accel - 2  # no second difference across the join
    left = summed - clip_statistics(b, "b")
    np.testing.assert_allclose(left.sum_x, clip_statistics(a).sum_x, atol=1e-9)
    assert [c[0] for c in left.clips] == ["a"]


def test_train_split_excludes_val_subjects(cmu_dir):
    clips = list_clips(cmu_dir, "train")
    assert clips and not {c.subject for c in clips} & VAL_SUBJECTS
    assert {c.subject for c in list_clips(cmu_dir, "val")} == VAL_SUBJECTS


# ---------------------------------------------------------------------- the command line


def _link_clips(cmu_dir: Path, folder: Path) -> None:
    folder.mkdir()
    for name in ("17/17.asf.gz", "17/17_03.amc.gz", "29/29.asf.gz", "29/29_01.amc.gz"):
        (folder / Path(name).name).symlink_to(cmu_dir / name)


def test_cli_build_denoise_sample(cmu_dir, tmp_path, clip):
    clips = tmp_path / "clips"
    _link_clips(cmu_dir, clips)
    model = tmp_path / "mine.npz"
    assert cli.main(["prior", "build", str(clips), "-o", str(model)]) == 0
    sidecar = json.loads(model.with_suffix(".json").read_text())
    assert [c["clip"] for c in sidecar["clips"]] == ["17_03", "29_01"]
    built = MotionPrior.load(model)
    assert built.joints == load_default().joints

    noisy_amc = tmp_path / "noisy.amc"
    noisy, _ = noise.gaussian(clip.skeleton, clip.dofs[:240], np.random.default_rng(6))
    from videomocap.skeleton import save_amc

    save_amc(noisy_amc, Motion(clip.skeleton, noisy, 120))
    asf = str(cmu_dir / "03" / "03.asf.gz")
    for extra in ([], ["--online"]):
        out = tmp_path / f"clean{len(extra)}.amc"
        assert cli.main(["prior", "denoise", "--asf", asf, "--amc", str(noisy_amc), "-o", str(out), *extra]) == 0
        clean = load_amc(out, clip.skeleton)
        assert clean.n_frames == 240
        assert _error_mm(clean.dofs, clip[:240]) < 0.6 * _error_mm(noisy, clip[:240])

    sample = tmp_path / "s.amc"
    assert cli.main(["prior", "sample", "-o", str(sample), "--frames", "60", "--seed", "2"]) == 0
    skeleton = load_asf(tmp_path / "s.asf")
    motion = load_amc(sample, skeleton)
    assert motion.n_frames == 60 and np.all(np.isfinite(motion.dofs))
    assert cli.main(["prior", "sample", "-o", str(tmp_path / "t.amc"), "--frames", "60", "--seed", "2"]) == 0
    assert (tmp_path / "t.amc").read_bytes() == sample.read_bytes()  # deterministic per seed
    assert cli.main(["prior", "denoise", "--amc", str(tmp_path / "missing.amc"), "-o", str(tmp_path / "x.amc")]) == 1
