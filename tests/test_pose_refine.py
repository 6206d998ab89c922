"""Pose refinement of the training views (havefun.pose_refine): identity at zero, gradients,
recovery of a known pose error, and the reconstruction loop with it (crops, resume, meta)."""

import json
import math

import pytest
import roma
import torch

from havefun.body import load_model
from havefun.pose_refine import PoseRefinement


def test_zero_correction_is_identity_and_differentiable():
    torch.manual_seed(0)
    pose, transl = torch.randn(3, 5, 3) * 0.5, torch.randn(3, 3)
    r = PoseRefinement(3, 5, transl_scale=0.2)
    p, t = r(pose, transl)
    torch.testing.assert_close(p, pose, atol=1e-6, rtol=1e-6)
    assert torch.equal(t, transl)
    (p.square().sum() + t.sum()).backward()
    assert torch.isfinite(r.rot.grad).all() and r.rot.grad.abs().sum() > 0
    assert torch.isfinite(r.transl.grad).all() and r.transl.grad.abs().sum() > 0
    assert float(r.penalty().detach()) == 0.0


def test_correction_composes_before_the_estimate_and_indexes_crops():
    r = PoseRefinement(2, 1, transl_scale=0.5)
    with torch.no_grad():
        r.rot[1, 0] = torch.tensor([0.0, 0.0, math.pi / 2])
        r.transl[1] = torch.tensor([1.0, 0.0, 0.0])
    pose = torch.tensor([[[math.pi / 2, 0.0, 0.0]], [[math.pi / 2, 0.0, 0.0]]])
    p, t = r(pose, torch.zeros(2, 3))
    want = roma.rotmat_to_rotvec(roma.rotvec_to_rotmat(r.rot[1, 0].detach()) @ roma.rotvec_to_rotmat(pose[1, 0]))
    torch.testing.assert_close(p[1, 0], want)
    torch.testing.assert_close(p[0], pose[0])
    assert t[1].tolist() == [0.5, 0.0, 0.0]
    # crops: rows pick their view
    pc, tc = r(pose[[1, 1, 0]], torch.zeros(3, 3), index=torch.tensor([1, 1, 0]))
    torch.testing.assert_close(pc[0], p[1]) and torch.testing.assert_close(tc[2], t[0])
    with pytest.raises(ValueError, match="expected pose"):
        r(pose[:1], torch.zeros(1, 3))
    d = r.describe()
    assert d["max_deg"] == pytest.approx(90.0) and d["max_transl"] == pytest.approx(0.5) and d["views"] == 2


def test_recovers_a_known_pose_error_from_joint_positions():
    """Corrections fitted to the true joints undo most of a simulated estimator error."""
    model = load_model("hand")
    g = torch.Generator().manual_seed(1)
    J = model.num_joints
    true = torch.zeros(2, J, 3)
    true[:, 2:] = torch.randn(2, J - 2, 3, generator=g) * 0.2
    est = true + torch.randn(2, J, 3, generator=g) * math.radians(4)
    tr = torch.zeros(2, 3)
    with torch.no_grad():
        target = model(true, transl=tr).joints
    r = PoseRefinement(2, J, transl_scale=0.02)
    opt = torch.optim.Adam(r.parameters(), lr=0.01)

    def err():
        p, t = r(est, tr)
        return (model(p, transl=t).joints - target).norm(dim=-1).mean()

    e0 = float(err())
    for _ in range(150):
        opt.zero_grad()
        loss = err()
        loss.backward()
        opt.step()
    assert float(err()) < 0.3 * e0, (e0, float(err()))


def test_reconstruction_with_pose_refinement(tmp_path):
    from tests.test_reconstruct import _cfg
    from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_subject
    from havefun.reconstruct import reconstruct

    cfg = BenchmarkConfig(kind="body", resolution=48, supersample=1, n_train=2, n_eval=2, texture_resolution=64, noise=NoiseConfig(level=1.0))
    subj = generate_subject(load_model("body"), "body", 23, tmp_path / "body", cfg)
    over = ("optim.lr_pose=0.01", "optim.iterations=4", "optim.checkpoint_every=2")
    a = reconstruct(_cfg(subj, tmp_path / "a", *over, kind="body"))  # crops of the body use their view's correction
    meta = json.loads((a / "meta.json").read_text())
    assert meta["pose_refinement"]["views"] == 2 and meta["pose_refinement"]["mean_deg"] > 0
    assert "pose_reg" in (a / "losses.csv").read_text().splitlines()[0]
    # killed after 2 steps and resumed: the corrections come back from the checkpoint
    reconstruct(_cfg(subj, tmp_path / "b", *over, "stop_after=2", kind="body"))
    b = reconstruct(_cfg(subj, tmp_path / "b", *over, kind="body"))
    sa = torch.load(a / "avatar.pt", weights_only=False)["state_dict"]
    sb = torch.load(b / "avatar.pt", weights_only=False)["state_dict"]
    for k in sa:
        torch.testing.assert_close(sa[k], sb[k], rtol=1e-5, atol=1e-6, msg=k)
    assert json.loads((b / "meta.json").read_text())["pose_refinement"] == pytest.approx(meta["pose_refinement"])
