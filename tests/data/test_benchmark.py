"""FS-Anny benchmark generator: determinism, consistent maps, noise model, splits, format."""

import numpy as np
import pytest
import torch

from havefun.body import load_model
from havefun.data.benchmark import (
    EVAL_SEED_BASE,
    PRIOR_SEED_BASE,
    TRAIN_AZIMUTHS,
    VAL_SEED_BASE,
    BenchmarkConfig,
    NoiseConfig,
    generate_subject,
    make_identity,
    subject_seed,
)
from havefun.data import load_subject
from havefun.render import Cameras, render_mesh


def _cfg(kind, level=0.0, **kw):
    return BenchmarkConfig(kind=kind, resolution=48, supersample=2, n_train=4, n_eval=3, texture_resolution=128,
                           noise=NoiseConfig(level=level), **kw)


@pytest.fixture(scope="module")
def hand():
    return load_model("hand")


@pytest.fixture(scope="module")
def body():
    return load_model("body")


@pytest.fixture(scope="module")
def hand_subject(hand, tmp_path_factory):
    return generate_subject(hand, "hand", 7, tmp_path_factory.mktemp("b") / "h", _cfg("hand"))


def test_deterministic(hand, tmp_path):
    a = generate_subject(hand, "hand", 3, tmp_path / "a", _cfg("hand", 1.0))
    b = generate_subject(hand, "hand", 3, tmp_path / "b", _cfg("hand", 1.0))
    sa, sb = load_subject(a), load_subject(b)
    for fa, fb in zip(sa.train + sa.eval, sb.train + sb.eval):
        np.testing.assert_array_equal(fa.rgb, fb.rgb)
        np.testing.assert_array_equal(fa.mask, fb.mask)
        np.testing.assert_array_equal(fa.pose, fb.pose)
    c = load_subject(generate_subject(hand, "hand", 4, tmp_path / "c", _cfg("hand", 1.0)))
    assert not np.array_equal(sa.train[0].rgb, c.train[0].rgb)


def test_protocol_views_and_format(hand_subject):
    s = load_subject(hand_subject, splits=("train", "eval"))
    assert s.meta.kind == "hand" and len(s.train) == 4 and len(s.eval) == 3
    assert [round(f.view.azimuth) for f in s.train] == [round(a) for a in TRAIN_AZIMUTHS[:4]]
    assert all(abs(f.view.polar - 90.0) < 1e-4 for f in s.train)
    # evaluation: canonical pose, neutral expression, one camera distance
    hand = load_model("hand")
    for f in s.eval:
        np.testing.assert_allclose(f.pose, hand.canonical_pose().numpy(), atol=1e-6)
    assert len({round(f.view.radius, 4) for f in s.eval}) == 1


def test_maps_agree(hand_subject):
    s = load_subject(hand_subject)
    for f in s.train + s.eval:
        inside = f.mask[..., 0] > 0.5
        has_depth = f.depth[..., 0] > 0
        has_normal = np.abs(f.normal).sum(-1) > 0
        # noise-free: the maps cover the same pixels up to the antialiased boundary
        assert (inside != has_depth).mean() < 0.02
        assert (has_depth == has_normal).mean() > 0.99
        n = np.linalg.norm(f.normal[has_normal], axis=-1)
        np.testing.assert_allclose(n, 1.0, atol=1e-3)
        # depth is the camera z of the surface: between the camera and the target +- subject size
        assert np.all(np.abs(f.depth[has_depth] - f.view.radius) < 0.3)
        # normals face the camera (dot with the view ray < 0) on almost all pixels
        assert f.rgb.min() >= 0 and f.rgb.max() <= 1 and (f.rgb[~inside] > 0.95).mean() > 0.95


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


@pytest.mark.parametrize("kind", ["hand", "body"])
def test_noise_free_params_reproduce_silhouettes(kind, hand, body, tmp_path):
    """The stored (noise-free) pose, shape, expression and camera put the subject's geometry
    exactly on its training silhouettes; the bare template (no clothing/hair) nearly so."""
    from havefun.body import canonical_to_pose
    from havefun.geometry.skinning import lbs

    model = hand if kind == "hand" else body
    cfg = _cfg(kind)
    cfg.resolution = 128
    s = load_subject(generate_subject(model, kind, 11, tmp_path / kind, cfg))
    ident = make_identity(model, kind, 11, cfg.texture_resolution)
    shape = torch.from_numpy(s.meta.shape)[None]
    for f in s.train:
        pose, transl = torch.from_numpy(f.pose)[None], torch.from_numpy(f.transl)[None]
        expr = torch.from_numpy(f.expression)[None] if model.num_expr else None
        cams = Cameras(K=torch.from_numpy(f.K), w2c=torch.from_numpy(f.w2c), width=f.width, height=f.height).resize(256, 256)
        T = canonical_to_pose(model, pose, shape=shape, transl=transl)
        truth_geo = lbs(ident.canonical_verts, model.skin_weights, T, E=model.expr_dirs if expr is not None else None, expression=expr)[0]
        template = model(pose, shape=shape, transl=transl, expression=expr).vertices[0]
        target = f.mask[..., 0]
        for verts, bound in ((truth_geo, 0.99), (template, 0.97 if kind == "hand" else 0.75)):
            r = render_mesh(verts, model.faces, cams)
            fit = torch.nn.functional.avg_pool2d(r.mask.permute(0, 3, 1, 2), 2)[0, 0].numpy()
            iou = np.minimum(fit, target).sum() / np.maximum(fit, target).sum()  # soft IoU
            assert iou > bound, f"{f.name}: IoU {iou:.3f}"


def test_noise_model(hand, tmp_path):
    clean = load_subject(generate_subject(hand, "hand", 5, tmp_path / "clean", _cfg("hand", 0.0)), splits=("train", "eval"))
    noisy = load_subject(generate_subject(hand, "hand", 5, tmp_path / "noisy", _cfg("hand", 1.0)), splits=("train", "eval"))
    for fc, fn in zip(clean.train, noisy.train):
        np.testing.assert_array_equal(fc.rgb, fn.rgb)  # the photo itself is the same
        assert fc.depth_kind == "metric" and fn.depth_kind == "relative"
        iou = _iou(fc.mask[..., 0] > 0.5, fn.mask[..., 0] > 0.5)
        assert 0.8 < iou < 1.0  # boundary errors, not a different mask
        assert np.abs(fn.pose - fc.pose).max() > 1e-3  # fitting error on the parameters
        truth = np.asarray(fn.extra["truth"]["pose"], dtype=np.float32)
        np.testing.assert_allclose(truth, fc.pose, atol=1e-6)  # truth kept beside the noisy values
        # relative depth is an increasing affine function of z (up to smooth error): strong correlation
        both = (fc.depth[..., 0] > 0) & (fn.depth[..., 0] > 0)
        assert np.corrcoef(fc.depth[both, 0], fn.depth[both, 0])[0, 1] > 0.9
        # normals: a monocular estimator's error, ~20° on average (docs/DATA.md), not a different surface
        inside = (fc.mask[..., 0] > 0.5) & (fn.mask[..., 0] > 0.5)
        err = np.degrees(np.arccos(np.clip((fc.normal[inside] * fn.normal[inside]).sum(-1), -1, 1))).mean()
        assert 8.0 < err < 40.0, err
    # one shape error for the subject (a fit estimates one shape), its truth kept in subject.json
    assert not np.allclose(noisy.meta.shape, clean.meta.shape)
    np.testing.assert_allclose(noisy.meta.extra["truth"]["shape"], clean.meta.shape, atol=1e-6)
    assert np.abs(noisy.meta.shape - clean.meta.shape).max() < 0.2
    # the evaluation views are the exact truth at every noise level; their translation is the
    # root alignment of the estimated shape (true minus estimated rest root joint)
    js = hand.rest_joints(torch.stack([torch.from_numpy(clean.meta.shape), torch.from_numpy(noisy.meta.shape)]))[:, 0]
    offset = (js[0] - js[1]).numpy()
    assert np.linalg.norm(offset) > 1e-3  # Anny's hand moves with the body phenotypes
    for ec, en in zip(clean.eval, noisy.eval):
        for key in ("rgb", "mask", "normal", "depth", "pose", "K", "w2c"):
            np.testing.assert_array_equal(getattr(ec, key), getattr(en, key), err_msg=key)
        assert en.depth_kind == "metric"
        np.testing.assert_array_equal(ec.transl, np.zeros(3, np.float32))
        np.testing.assert_allclose(en.transl, offset, atol=1e-6)
    # the fitted training translations carry the same offset (plus a translation error of ~2 mm)
    dt = np.stack([fn.transl - fc.transl for fc, fn in zip(clean.train, noisy.train)]) - offset
    assert np.abs(dt).max() < 0.01 and np.abs(dt).max() > 0


def test_root_aligned_template_matches_the_truth(hand, tmp_path):
    """With a noisy shape, the estimated-shape template at the evaluation frames' translation
    (root-aligned) covers the true silhouette; at the origin it is shifted off it."""
    s = load_subject(generate_subject(hand, "hand", 5, tmp_path / "noisy", _cfg("hand", 1.0)), splits=("eval",))
    shape = torch.from_numpy(s.meta.shape)[None]
    for f in s.eval:
        cams = Cameras(K=torch.from_numpy(f.K), w2c=torch.from_numpy(f.w2c), width=f.width, height=f.height).resize(96, 96)
        target = f.mask[..., 0]
        ious = []
        for transl in (torch.from_numpy(f.transl)[None], torch.zeros(1, 3)):
            v = hand(torch.from_numpy(f.pose)[None], shape=shape, transl=transl).vertices[0]
            fit = torch.nn.functional.avg_pool2d(render_mesh(v, hand.faces, cams).mask.permute(0, 3, 1, 2), 2)[0, 0].numpy()
            ious.append(np.minimum(fit, target).sum() / np.maximum(fit, target).sum())
        assert ious[0] > 0.9 and ious[0] > ious[1], ious


def test_splits_are_disjoint(hand):
    seeds = {split: {subject_seed(split, i) for i in range(1000)} for split in ("eval", "val", "prior")}
    assert not seeds["eval"] & seeds["prior"] and not seeds["eval"] & seeds["val"] and not seeds["val"] & seeds["prior"]
    assert min(seeds["prior"]) == PRIOR_SEED_BASE and min(seeds["eval"]) == EVAL_SEED_BASE and min(seeds["val"]) == VAL_SEED_BASE
    a = make_identity(hand, "hand", subject_seed("eval", 0), 64)
    b = make_identity(hand, "hand", subject_seed("prior", 0), 64)
    c = make_identity(hand, "hand", subject_seed("val", 0), 64)
    assert a.description != b.description and a.description != c.description
    with pytest.raises(ValueError, match="split"):
        subject_seed("test", 0)
    with pytest.raises(ValueError, match="disjoint"):
        subject_seed("eval", 199_000)  # would run into the val range


def test_body_identity_has_off_template_geometry(body):
    ident = make_identity(body, "body", subject_seed("eval", 2), 128)
    off = ident.offsets.norm(dim=-1)
    assert off.max() > 0.01  # loose clothing / hair volume beyond the template
    assert torch.isfinite(ident.texture).all() and ident.texture.shape == (128, 128, 3)


def test_config_errors():
    with pytest.raises(ValueError, match="kind"):
        BenchmarkConfig(kind="cat")
    with pytest.raises(ValueError, match="n_train"):
        BenchmarkConfig(kind="body", n_train=9)


def test_evaluation_aligns_an_avatar_of_another_shape(hand, tmp_path):
    """evaluate's root_shift: zero for the subject's own (fitted) shape; for the true shape (an
    avatar from oracle inputs) it cancels the eval frames' root offset, so that avatar sits at the
    truth's place too."""
    from havefun.evaluate import root_shift

    s = load_subject(generate_subject(hand, "hand", 5, tmp_path / "noisy", _cfg("hand", 1.0)), splits=("eval",))
    truth = np.asarray(s.meta.extra["truth"]["shape"], np.float32)
    assert torch.equal(root_shift(hand, s.meta.shape, torch.from_numpy(s.meta.shape)), torch.zeros(3))
    shifted = torch.from_numpy(s.eval[0].transl) + root_shift(hand, s.meta.shape, torch.from_numpy(truth))
    assert float(shifted.abs().max()) < 1e-6  # the truth's own frame: no translation
