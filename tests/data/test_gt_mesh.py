"""The benchmark's true surface (gt/mesh.npz): written by the generator, it is the surface the
evaluation views show, and the format's writer checks it."""

import numpy as np
import pytest
import torch

from havefun.body import load_model
from havefun.data import load_gt_mesh, load_subject, write_subject
from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_subject
from havefun.render import Cameras, render_mesh


@pytest.fixture(scope="module")
def hand_subject(tmp_path_factory):
    cfg = BenchmarkConfig(kind="hand", resolution=64, supersample=1, n_train=2, n_eval=3, texture_resolution=64,
                          noise=NoiseConfig(level=0.0))
    return generate_subject(load_model("hand"), "hand", 9, tmp_path_factory.mktemp("g") / "h", cfg)


def test_gt_mesh_is_the_surface_of_the_evaluation_views(hand_subject):
    gt = load_gt_mesh(hand_subject)
    assert gt is not None
    v, f = gt
    assert v.dtype == np.float32 and f.dtype == np.int32 and v.shape[1] == 3 and f.shape[1] == 3
    assert 0.1 < float(np.ptp(v, axis=0).max()) < 0.4  # a hand, in metres
    s = load_subject(hand_subject, splits=("train", "eval"))
    for fr in s.eval:
        cams = Cameras(K=torch.from_numpy(fr.K), w2c=torch.from_numpy(fr.w2c), width=fr.width, height=fr.height)
        r = render_mesh(torch.from_numpy(v), torch.from_numpy(f), cams)
        ours, theirs = r.mask[0, ..., 0].numpy() > 0.5, fr.mask[..., 0] > 0.5
        iou = (ours & theirs).sum() / (ours | theirs).sum()
        assert iou > 0.98, iou


def test_no_gt_mesh_is_none(tmp_path):
    assert load_gt_mesh(tmp_path) is None


def test_writer_checks_the_gt_mesh(hand_subject, tmp_path):
    s = load_subject(hand_subject, splits=("train", "eval"))
    v, f = load_gt_mesh(hand_subject)
    with pytest.raises(ValueError, match=r"write_subject\(\): gt_mesh must be finite verts \[V, 3\] and faces \[F, 3\]"):
        write_subject(tmp_path / "x", s.meta, s.train, s.eval, gt_mesh=(v, f + len(v)))
    assert not (tmp_path / "x").exists()
