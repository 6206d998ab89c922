"""Tests of havefun.metrics: PSNR (full, masked), SSIM vs scikit-image, LPIPS availability,
evaluate_views, the evaluation image grid and the metrics file, geometry metrics on analytic
shapes."""

import json
import math

import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity

from havefun import losses, metrics
from havefun import lpips as lpips_mod
from havefun.metrics import (
    PSNR_CAP_DB,
    composite_on_white,
    evaluate_views,
    image_grid,
    lpips_metric,
    GEOMETRY_KEYS,
    geometry_metrics,
    mask_iou,
    psnr,
    ssim,
    write_metrics_json,
)

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


def _sk_ssim(a, b):
    return structural_similarity(
        a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1, channel_axis=-1
    )


def _structured(H=48, W=40, seed=0):
    """Smooth gradients, a checkerboard, a disc: the kind of content renders have."""
    yy, xx = np.meshgrid(np.linspace(0, 1, H), np.linspace(0, 1, W), indexing="ij")
    checker = ((np.floor(yy * 6) + np.floor(xx * 6)) % 2)
    disc = ((yy - 0.5) ** 2 + (xx - 0.4) ** 2 < 0.08).astype(np.float64)
    img = np.stack([0.6 * xx + 0.2 * checker, 0.3 + 0.5 * disc, 0.5 + 0.4 * np.sin(8 * yy) * xx], -1)
    return np.clip(img, 0, 1)


@pytest.fixture
def no_lpips(monkeypatch):
    monkeypatch.setattr(metrics, "lpips_status", lambda *a, **k: (False, "no LPIPS-alex weights (test)"))


# ----------------------------------------------------------------------------------------------
# PSNR
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("sigma", [0.01, 0.05, 0.1])
def test_psnr_of_gaussian_noise(device, sigma):
    g = _gen(1)
    gt = torch.full((2, 64, 64, 3), 0.5).to(device)  # mid-grey: noise of <= 0.1 is never clipped
    pred = gt + sigma * torch.randn(2, 64, 64, 3, generator=g).to(device)
    got = psnr(pred, gt)
    assert got.shape == (2,)
    # 12,288 samples per image: the sample variance is within ~4 % -> +-0.2 dB
    np.testing.assert_allclose(got.cpu().numpy(), -10 * math.log10(sigma**2), atol=0.2)
    # data_range scales as expected: same images in [0, 255]
    torch.testing.assert_close(psnr(255 * pred, 255 * gt, data_range=255.0), got, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("device", DEVICES)
def test_psnr_identical_images_capped(device):
    x = torch.rand(3, 16, 16, 3, generator=_gen(2)).to(device)
    got = psnr(x, x)
    assert torch.isfinite(got).all()
    torch.testing.assert_close(got, torch.full((3,), PSNR_CAP_DB, device=device))
    assert PSNR_CAP_DB == 100.0
    # a tiny but non-zero error stays below the cap
    assert float(psnr(x + 1e-3, x)[0]) == pytest.approx(60.0, abs=1e-3)


@pytest.mark.parametrize("device", DEVICES)
def test_psnr_masked_matches_manual(device):
    g = _gen(3)
    gt = torch.rand(2, 20, 18, 3, generator=g, dtype=torch.float64)
    pred = (gt + 0.1 * torch.randn(2, 20, 18, 3, generator=g, dtype=torch.float64)).clamp(0, 1)
    m = torch.rand(2, 20, 18, 1, generator=g, dtype=torch.float64)  # soft: binarised at 0.5
    want = []
    for i in range(2):
        sel = m[i, ..., 0].numpy() > 0.5
        err = ((pred[i].numpy() - gt[i].numpy())[sel] ** 2).mean()
        want.append(10 * np.log10(1.0 / err))
    got = psnr(pred.to(device), gt.to(device), m.to(device))
    np.testing.assert_allclose(got.cpu().numpy(), want, rtol=1e-12)
    # numpy inputs and a [N, H, W] mask give the same
    got_np = psnr(pred.numpy(), gt.numpy(), m[..., 0].numpy())
    np.testing.assert_allclose(got_np.numpy(), want, rtol=1e-12)
    # the error outside the mask does not matter
    pred2 = pred.clone()
    pred2[(m <= 0.5).expand_as(pred2)] = 0.0
    torch.testing.assert_close(psnr(pred2, gt, m), psnr(pred, gt, m))
    # an empty mask: NaN for that view only
    m0 = m.clone()
    m0[1] = 0
    out = psnr(pred, gt, m0)
    assert math.isfinite(float(out[0])) and math.isnan(float(out[1]))


# ----------------------------------------------------------------------------------------------
# SSIM
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("device", DEVICES)
def test_ssim_matches_scikit_image(device):
    rng = np.random.default_rng(4)
    cases = []
    a = rng.random((33, 45, 3))
    cases.append((a, np.clip(a + 0.1 * rng.standard_normal(a.shape), 0, 1)))  # random + noise
    cases.append((a, rng.random((33, 45, 3))))  # unrelated random
    s = _structured()
    cases.append((s, np.clip(s * 0.8 + 0.1 + 0.03 * rng.standard_normal(s.shape), 0, 1)))  # structured
    cases.append((s, np.roll(s, 2, axis=1)))  # structured, shifted
    cases.append((s, s))  # identical
    for x, y in cases:
        want = _sk_ssim(x, y)
        got64 = ssim(torch.from_numpy(x[None]).to(device), torch.from_numpy(y[None]).to(device))
        assert float(got64[0]) == pytest.approx(want, abs=1e-7)
        x32, y32 = x.astype(np.float32), y.astype(np.float32)
        got32 = ssim(torch.from_numpy(x32[None]).to(device), torch.from_numpy(y32[None]).to(device))
        assert float(got32[0]) == pytest.approx(_sk_ssim(x32, y32), abs=1e-4)
    # batched == one by one
    xb = np.stack([c[0] for c in cases[2:]])
    yb = np.stack([c[1] for c in cases[2:]])
    np.testing.assert_allclose(ssim(xb, yb).numpy(), [_sk_ssim(x, y) for x, y in cases[2:]], atol=1e-7)


def test_ssim_single_channel_and_too_small():
    rng = np.random.default_rng(5)
    x = rng.random((1, 11, 11, 1))
    y = rng.random((1, 11, 11, 1))
    want = _sk_ssim(x[0], y[0])
    assert float(ssim(x, y)[0]) == pytest.approx(want, abs=1e-7)
    with pytest.raises(ValueError, match=r"ssim\(\): images must be at least 11x11 pixels"):
        ssim(np.zeros((1, 10, 30, 3)), np.zeros((1, 10, 30, 3)))


# ----------------------------------------------------------------------------------------------
# LPIPS, IoU, compositing
# ----------------------------------------------------------------------------------------------


def test_lpips_metric_none_when_unavailable(no_lpips, monkeypatch):
    monkeypatch.setattr(metrics, "load_lpips", lambda *a, **k: pytest.fail("must not build a model"))
    x = torch.rand(2, 16, 16, 3)
    assert lpips_metric(x, x) is None


def test_lpips_metric_in_this_environment():
    ok, _ = lpips_mod.lpips_status("alex")
    x = torch.rand(1, 32, 32, 3)
    out = lpips_metric(x, x)
    assert (out is None) == (not ok)
    if ok:
        assert out.tolist() == [0.0]


def test_lpips_metric_chunks_and_backbone(monkeypatch):
    nets = []

    class Fake(torch.nn.Module):
        def forward(self, a, b, normalize=False):
            assert normalize and a.shape[1] == 3  # NCHW in [0, 1]
            return (a - b).abs().mean(dim=(1, 2, 3))

    monkeypatch.setattr(metrics, "lpips_status", lambda net, *a, **k: (True, "fake"))
    monkeypatch.setattr(metrics, "load_lpips", lambda net, *a, **k: nets.append(net) or Fake())
    a = torch.zeros(5, 12, 12, 3)
    b = torch.ones(5, 12, 12, 3) * torch.linspace(0, 1, 5).view(5, 1, 1, 1)
    out = lpips_metric(a, b, chunk=2)  # chunks of 2, 2, 1
    torch.testing.assert_close(out, torch.linspace(0, 1, 5))
    lpips_metric(a, b, net="vgg")
    assert nets == ["alex", "vgg"]
    a, b = torch.zeros(5, 32, 40, 3), torch.ones(5, 32, 40, 3) * torch.linspace(0, 1, 5).view(5, 1, 1, 1)
    ev = evaluate_views(a, b, torch.zeros(5, 32, 40, 1), check_background=False)
    assert ev["protocol"]["lpips"] == "lpips-alex v0.1" and ev["lpips"]["mean"] == pytest.approx(0.5)
    # views below AlexNet's 31 px: n/a with the reason, not an error
    ev = evaluate_views(a[:, :12, :12], b[:, :12, :12], torch.zeros(5, 12, 12, 1), check_background=False)
    assert ev["lpips"]["mean"] is None and "12x12 px, smaller than LPIPS-alex's 31 px" in ev["lpips"]["reason"]


def test_mask_iou_hand_built():
    p = torch.zeros(3, 2, 2, 1)
    g = torch.zeros(3, 2, 2, 1)
    p[0, 0, :] = 1  # 2 pixels
    g[0, :, 0] = 1  # 2 pixels, 1 shared -> 1/3
    p[1] = 0.7
    g[1] = 0.9  # identical after binarising -> 1
    # view 2: both empty -> 1
    torch.testing.assert_close(mask_iou(p, g), torch.tensor([1 / 3, 1.0, 1.0]))


def test_composite_on_white():
    rgb = torch.tensor([0.2, 0.4, 0.6]).view(1, 1, 1, 3).repeat(1, 1, 3, 1)
    a = torch.tensor([1.0, 0.5, 0.0]).view(1, 1, 3, 1)
    out = composite_on_white(rgb, a)
    torch.testing.assert_close(out[0, 0], torch.tensor([[0.2, 0.4, 0.6], [0.6, 0.7, 0.8], [1.0, 1.0, 1.0]]))


# ----------------------------------------------------------------------------------------------
# evaluate_views, grid, json
# ----------------------------------------------------------------------------------------------


def _views(N=4, H=24, W=20, seed=6):
    g = _gen(seed)
    yy, xx = torch.meshgrid(torch.linspace(-1, 1, H), torch.linspace(-1, 1, W), indexing="ij")
    m = (xx**2 + yy**2 < 0.5).float()[None, :, :, None].repeat(N, 1, 1, 1)
    fg = torch.rand(N, H, W, 3, generator=g)
    gt = fg * m + (1 - m)  # on white
    pred = (gt + 0.05 * torch.randn(N, H, W, 3, generator=g)).clamp(0, 1)
    return pred, gt, m


def test_evaluate_views_structure_and_values(no_lpips):
    pred, gt, m = _views()
    pm = m.clone()
    pm[0, :, :10] = 0
    out = evaluate_views(pred, gt, m, pm)
    assert out["n_views"] == 4
    for k in ("psnr", "psnr_masked", "ssim", "mask_iou"):
        assert len(out[k]["per_view"]) == 4 and out[k]["n"] == 4
        assert out[k]["mean"] == pytest.approx(np.mean(out[k]["per_view"]))
    np.testing.assert_allclose(out["psnr"]["per_view"], psnr(pred, gt).double().numpy(), rtol=1e-6)
    np.testing.assert_allclose(out["psnr_masked"]["per_view"], psnr(pred, gt, m).double().numpy(), rtol=1e-6)
    np.testing.assert_allclose(out["ssim"]["per_view"], ssim(pred, gt).double().numpy(), rtol=1e-6)
    np.testing.assert_allclose(out["mask_iou"]["per_view"], mask_iou(pm, m).double().numpy(), rtol=1e-6)
    assert out["mask_iou"]["per_view"][0] < 1.0 and out["mask_iou"]["per_view"][1] == 1.0
    # the background is exactly white in both, so the masked PSNR is lower than the full one
    assert out["psnr_masked"]["mean"] < out["psnr"]["mean"]
    assert out["lpips"] == {
        "per_view": None, "mean": None, "n": 0, "reason": "unavailable: no LPIPS-alex weights (test)"
    }
    assert out["protocol"]["background"].startswith("white")
    # without a predicted mask
    out2 = evaluate_views(pred.numpy(), gt.numpy(), m[..., 0].numpy())
    assert out2["mask_iou"]["mean"] is None and out2["mask_iou"]["reason"] == "no predicted mask"
    assert out2["psnr"]["mean"] == pytest.approx(out["psnr"]["mean"])
    # chunked SSIM is the same as one batch
    assert evaluate_views(pred, gt, m, chunk=3)["ssim"]["per_view"] == pytest.approx(out["ssim"]["per_view"])


def test_evaluate_views_warns_on_non_white_background(no_lpips):
    pred, gt, m = _views()
    black = gt * m  # black background
    with pytest.warns(UserWarning, match="not white"):
        evaluate_views(pred, black, m)


def test_evaluate_views_bad_inputs():
    pred, gt, m = _views()
    with pytest.raises(ValueError, match=r"evaluate_views\(\): pred_rgb and gt_rgb must have the same shape"):
        evaluate_views(pred, gt[:, :, :10], m)
    with pytest.raises(ValueError, match=r"evaluate_views\(\): gt_rgb must be a float tensor of shape \[N, H, W, 3\].*\(4, 24, 20, 4\)"):
        evaluate_views(pred, torch.cat([gt, m], -1), m)
    with pytest.raises(ValueError, match=r"evaluate_views\(\): gt_mask and pred_rgb must have the same \[N, H, W\]"):
        evaluate_views(pred, gt, m[:2])
    with pytest.raises(ValueError, match=r"psnr\(\): pred must be float in \[0, 1\]"):
        psnr(np.zeros((1, 4, 4, 3), np.uint8), np.zeros((1, 4, 4, 3), np.uint8))
    with pytest.raises(TypeError, match=r"ssim\(\): pred must be a torch.Tensor or numpy array"):
        ssim([[0.0]], [[0.0]])
    with pytest.raises(ValueError, match=r"psnr\(\): data_range must be > 0"):
        psnr(pred, gt, data_range=0)


def test_image_grid_layout_and_content():
    pred, gt, m = _views(N=5, H=8, W=6)
    pred[1] = gt[1]  # a perfect view
    grid = image_grid(pred, gt, ncols=2, pad=2)
    H, W, pad = 8, 6, 2
    cell_w = 3 * W + 2 * pad
    assert grid.dtype == np.uint8
    assert grid.shape == (3 * (H + pad) + pad, 2 * (cell_w + pad) + pad, 3)
    to8 = lambda a: np.round(np.clip(a.numpy(), 0, 1) * 255).astype(np.uint8)  # noqa: E731
    # view 3 is row 1, column 1
    y0, x0 = pad + 1 * (H + pad), pad + 1 * (cell_w + pad)
    np.testing.assert_array_equal(grid[y0 : y0 + H, x0 : x0 + W], to8(pred[3]))
    np.testing.assert_array_equal(grid[y0 : y0 + H, x0 + W + pad : x0 + 2 * W + pad], to8(gt[3]))
    # the perfect view's heat map is the colour map's minimum (near black), the others are brighter
    x1 = pad + 1 * (cell_w + pad)
    heat_perfect = grid[pad : pad + H, x1 + 2 * (W + pad) : x1 + 3 * W + 2 * pad].astype(int)
    heat_other = grid[pad : pad + H, pad + 2 * (W + pad) : pad + 3 * W + 2 * pad].astype(int)
    assert heat_perfect.max() <= 4 and heat_other.mean() > heat_perfect.mean() + 20
    # unused last cell (5 views in a 3 x 2 grid) stays white
    assert (grid[pad + 2 * (H + pad) :, pad + cell_w + pad :] == 255).all()
    assert image_grid(pred, gt, ncols=10).shape[1] == 5 * (cell_w + pad) + pad  # ncols > N
    with pytest.raises(ValueError, match=r"image_grid\(\): ncols must be a positive int, got 0"):
        image_grid(pred, gt, ncols=0)
    with pytest.raises(ValueError, match=r"image_grid\(\): pred and gt must have the same shape"):
        image_grid(pred, gt[:2])


def test_write_metrics_json_roundtrip(tmp_path, no_lpips):
    pred, gt, m = _views()
    m0 = m.clone()
    m0[2] = 0  # masked PSNR undefined for view 2
    out = evaluate_views(pred, gt, m0, check_background=False)
    assert out["psnr_masked"]["per_view"][2] is None and out["psnr_masked"]["n"] == 3
    meta = {"perceptual": losses.Perceptual("ssim").describe(), "path": tmp_path, "arr": np.arange(3),
            "t": torch.tensor([1.5, float("inf")]), "flag": np.bool_(True)}
    dst = tmp_path / "sub" / "metrics.json"
    write_metrics_json(dst, out, meta)
    text = dst.read_text()
    assert "NaN" not in text and "Infinity" not in text
    back = json.loads(text)
    assert back["metrics"]["psnr"]["per_view"] == pytest.approx(out["psnr"]["per_view"])
    assert back["metrics"]["lpips"]["mean"] is None
    assert back["meta"]["perceptual"]["name"] == "ssim"
    assert back["meta"]["arr"] == [0, 1, 2] and back["meta"]["t"] == [1.5, None] and back["meta"]["flag"] is True
    assert back["meta"]["path"] == str(tmp_path)
    assert [p.name for p in dst.parent.iterdir()] == ["metrics.json"]  # no temp left behind
    with pytest.raises(TypeError, match=r"write_metrics_json\(\): cannot store a object"):
        write_metrics_json(tmp_path / "x.json", {"a": object()}, {})
    assert not (tmp_path / "x.json").exists()


# ----------------------------------------------------------------------------------------------
# geometry
# ----------------------------------------------------------------------------------------------


def _sphere(r, sub=5, centre=(0.0, 0.0, 0.0)):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=sub, radius=r)
    return m.vertices + np.asarray(centre), m.faces


def test_geometry_identical_meshes():
    v, f = _sphere(0.1)
    g = geometry_metrics(v, f, v, f, n_points=5000)
    assert g["chamfer_cm"] < 1e-4 and g["chamfer_to_gt_cm"] < 1e-4 and g["chamfer_from_gt_cm"] < 1e-4
    assert g["normal_consistency"] == pytest.approx(1.0, abs=1e-6)
    assert g["fscore_1cm"] == 1.0 and g["fscore_2cm"] == 1.0
    assert g["n_points"] == 5000
    assert set(GEOMETRY_KEYS) <= set(g)


@pytest.mark.parametrize("r_gt, f1, f2", [(0.115, 0.0, 1.0), (0.105, 1.0, 1.0), (0.125, 0.0, 0.0)])
def test_geometry_concentric_spheres_known_distances(r_gt, f1, f2):
    """A sphere of radius 10 cm against a scaled one: every point of one is |R - r| from the other
    (up to the polyhedral approximation, < 0.01 cm at 5 subdivisions), so the Chamfer distance is
    |R - r| in both directions, and the F-score is 1 or 0 by whether |R - r| is under the threshold."""
    vi, fi = _sphere(0.100)
    vo, fo = _sphere(r_gt)
    g = geometry_metrics(vi, fi, vo, fo, n_points=8000)
    gap_cm = (r_gt - 0.100) * 100
    for k in ("chamfer_cm", "chamfer_to_gt_cm", "chamfer_from_gt_cm"):
        assert g[k] == pytest.approx(gap_cm, abs=0.01), k
    assert g["normal_consistency"] > 0.999
    assert g["fscore_1cm"] == f1 and g["fscore_2cm"] == f2
    assert g["precision_1cm"] == g["recall_1cm"] == f1


def test_geometry_is_asymmetric_for_a_partial_avatar():
    """An avatar that is only the upper half of the true sphere is accurate but incomplete."""
    v, f = _sphere(0.1)
    centre_y = v[f].mean(1)[:, 1]
    half = f[centre_y > 0]
    g = geometry_metrics(v, half, v, f, n_points=6000)
    assert g["chamfer_to_gt_cm"] < 1e-4 and g["precision_1cm"] == 1.0
    assert g["chamfer_from_gt_cm"] > 2.0  # the lower half is up to 10 cm away
    assert g["chamfer_cm"] == pytest.approx((g["chamfer_to_gt_cm"] + g["chamfer_from_gt_cm"]) / 2)
    assert 0.3 < g["recall_1cm"] < 0.7
    assert g["fscore_1cm"] == pytest.approx(2 * g["recall_1cm"] / (1 + g["recall_1cm"]))


def test_geometry_normal_consistency_of_a_tilted_plane():
    """Two unit squares 30 degrees apart through the same line: |cos 30°| both ways."""
    sq = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    c, s_ = math.cos(math.radians(30)), math.sin(math.radians(30))
    tilted = sq @ np.array([[1, 0, 0], [0, c, s_], [0, -s_, c]])
    g = geometry_metrics(tilted, f, sq, f, n_points=4000)
    assert g["normal_consistency"] == pytest.approx(c, abs=1e-5)


def test_geometry_sampling_is_uniform_and_deterministic():
    from havefun.metrics import _trimesh, sample_surface

    # a 1 x 1 square split into a large and a small triangle pair: points fall by area
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.1, 0, 0]], dtype=np.float32)
    f = np.array([[0, 4, 2], [4, 1, 2], [0, 2, 3]])
    m = _trimesh("t", "mesh", v, f)
    p, n = sample_surface(m, 20000, seed=3)
    assert abs(float((p[:, 0] < 0.5).mean()) - 0.5) < 0.02
    assert np.allclose(np.abs(n), [0.0, 0.0, 1.0])
    p2, _ = sample_surface(m, 20000, seed=3)
    assert np.array_equal(p, p2)


def test_geometry_errors():
    v, f = _sphere(0.1, sub=1)
    with pytest.raises(ValueError, match=r"geometry_metrics\(\): pred vertices must be float \[V, 3\]"):
        geometry_metrics(v[:, :2], f, v, f)
    with pytest.raises(ValueError, match=r"geometry_metrics\(\): gt faces index vertices outside"):
        geometry_metrics(v, f, v[:5], f)
    with pytest.raises(ValueError, match=r"geometry_metrics\(\): the pred mesh has zero area"):
        geometry_metrics(np.zeros_like(v), f, v, f)
    # torch tensors are accepted as well
    g = geometry_metrics(torch.from_numpy(v).float(), torch.from_numpy(f), v, f, n_points=500)
    assert g["chamfer_cm"] < 1e-4
