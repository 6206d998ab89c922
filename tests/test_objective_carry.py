"""Colour carried from the observed surface (loss.tex_carry; havefun.objective): which template triangles
the training views see, the nearest seen triangle of every other, and the loss that carries its colour."""

from types import SimpleNamespace

import pytest
import torch

from havefun.geometry import TemplateMesh
from havefun.geometry._synthetic import capsule_mesh
from havefun.objective import carry_targets, template_face_views, texture_carry
from havefun.texture import TextureField


def _capsule_avatar(extra_faces: int = 0):
    v, f = capsule_mesh(1.0, 0.15)
    v = v.float()
    tex = TextureField([-0.2, -0.2, -0.2], [1.2, 0.2, 0.2], n_levels=4, base_res=4, max_res=64, log2_hashmap_size=12)
    return SimpleNamespace(surface=TemplateMesh(v, f), texture=tex), v, f


def test_carry_targets_are_the_nearest_seen_centroids():
    av, v, f = _capsule_avatar()
    cen = v[f.long()].mean(1)
    cos = torch.where(cen[:, 0] < 0.4, torch.full((f.shape[0],), 0.9), torch.full((f.shape[0],), 0.2))
    unseen, target = carry_targets(av, cos, 0.5)
    assert torch.equal(unseen, cos < 0.5)
    seen_c = cen[~unseen]
    brute = seen_c[torch.cdist(cen, seen_c).argmin(1)]
    torch.testing.assert_close(target[unseen], brute[unseen])
    torch.testing.assert_close(target[~unseen], cen[~unseen])  # a seen triangle is its own
    assert float(target[unseen][:, 0].max()) < 0.4  # carried from the seen end
    # triangles past the template's own (the caps of its openings) count as unseen
    short = cos[: f.shape[0] - 10]
    unseen2, _ = carry_targets(av, short, 0.5)
    assert bool(unseen2[-10:].all())
    # nothing seen: nothing to carry
    none, _ = carry_targets(av, torch.zeros(f.shape[0]), 0.5)
    assert not bool(none.any())


@pytest.mark.parametrize("SEED", [0, 1])
def test_texture_carry_pulls_unseen_colours_to_the_seen_ones_only(SEED):  # noqa: N803 - the seed, by its name
    """A capsule whose seen end (x < 0.4) the photos colour red and whose unseen end a first fit left blue:
    with the photos' term kept on the seen end, the carry term turns the unseen end red, and the seen end
    stays red (the targets are detached: the seen colours are not pulled towards the unseen ones)."""
    from havefun.config import LossConfig
    from havefun.objective import _surface_samples

    torch.manual_seed(SEED)  # the texture field's initial table and MLP
    av, v, f = _capsule_avatar()
    cen = v[f.long()].mean(1)
    cos = torch.where(cen[:, 0] < 0.4, torch.full((f.shape[0],), 0.9), torch.zeros(f.shape[0]))
    unseen, target = carry_targets(av, cos, 0.5)
    mesh = SimpleNamespace(verts=v, faces=f.to(torch.int32))
    red, blue = torch.tensor([0.9, 0.1, 0.1]), torch.tensor([0.1, 0.1, 0.9])
    opt = torch.optim.Adam(av.texture.parameters(), lr=0.02)

    def photo_term(gen, seen_only):
        p = _surface_samples(mesh, 2048, gen)
        want = torch.where((p[:, :1] < 0.4), red, blue)
        keep = (p[:, 0] < 0.4) if seen_only else torch.ones(p.shape[0], dtype=torch.bool)
        return (av.texture(p[keep]) - want[keep]).square().mean()

    for step in range(150):  # the start: red where seen, blue elsewhere
        loss = photo_term(torch.Generator().manual_seed(step), seen_only=False)
        opt.zero_grad()
        loss.backward()
        opt.step()
    probe_seen = torch.tensor([[0.2, 0.15, 0.0], [0.3, 0.0, 0.15]])
    probe_unseen = torch.tensor([[0.8, 0.15, 0.0], [0.9, 0.0, -0.15]])
    assert float((av.texture(probe_unseen).detach() - blue).abs().max()) < 0.2
    lw = LossConfig(tex_carry_points=2048)
    first = float(texture_carry(av, mesh, lw, torch.Generator().manual_seed(0), unseen, target).detach())
    for step in range(150):
        g = torch.Generator().manual_seed(1000 + step)
        loss = photo_term(g, seen_only=True) + texture_carry(av, mesh, lw, g, unseen, target)
        opt.zero_grad()
        loss.backward()
        opt.step()
    last = float(texture_carry(av, mesh, lw, torch.Generator().manual_seed(0), unseen, target).detach())
    assert last < 0.3 * first
    assert float((av.texture(probe_unseen).detach() - red).abs().max()) < 0.25  # the unseen end carries the seen colour
    assert float((av.texture(probe_seen).detach() - red).abs().max()) < 0.15
    # no unseen triangle: the term is zero
    zero = texture_carry(av, mesh, lw, torch.Generator().manual_seed(0), torch.zeros_like(unseen), target)
    assert float(zero) == 0.0


def test_template_face_views_sees_the_front_not_the_back():
    pytest.importorskip("anny")
    from havefun.body import load_model
    from havefun.render.camera import Cameras, intrinsics_from_fov, look_at

    model = load_model("hand")
    shape = torch.zeros(1, model.num_shape)
    pose = torch.zeros(1, model.num_joints, 3)
    verts = model(pose, shape=shape).vertices[0]
    c = verts.mean(0)
    eye = c + torch.tensor([0.0, 0.0, 0.6])
    cams = Cameras(K=intrinsics_from_fov(30.0, 128, 128)[None], w2c=look_at(eye, c), width=128, height=128)
    tgt = {"cameras": cams, "pose": pose, "transl": torch.zeros(1, 3), "expression": torch.zeros(1, 0)}
    cos = template_face_views(model, tgt, shape)
    assert cos.shape == (model.faces.shape[0],) and float(cos.min()) >= 0 and float(cos.max()) <= 1
    tri = verts[model.faces.long()]
    n = torch.nn.functional.normalize(torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), dim=-1)
    to_cam = torch.nn.functional.normalize(eye - tri.mean(1), dim=-1)
    facing = (n * to_cam).sum(-1)
    seen = cos > 0
    assert 0.2 < float(seen.float().mean()) < 0.7
    assert bool((facing[seen] > 0).all())  # only triangles that face the camera
    torch.testing.assert_close(cos[seen], facing[seen], atol=1e-4, rtol=0)
    assert float(seen[facing < -0.2].float().mean()) == 0.0  # the back is not seen
    # a second camera behind the hand sees the back too
    eye2 = c - torch.tensor([0.0, 0.0, 0.6])
    cams2 = Cameras(K=intrinsics_from_fov(30.0, 128, 128)[None].expand(2, 3, 3), w2c=torch.cat([look_at(eye, c), look_at(eye2, c)]),
                    width=128, height=128)
    tgt2 = {"cameras": cams2, "pose": pose.expand(2, -1, -1), "transl": torch.zeros(2, 3), "expression": torch.zeros(2, 0)}
    assert float((template_face_views(model, tgt2, shape) > 0).float().mean()) > float(seen.float().mean()) + 0.2


def test_tex_carry_in_a_run_and_its_config_errors(hand_subject, tmp_path):
    """loss.tex_carry > 0 adds the tex_carry column to losses.csv; bad settings are one-line errors naming the key."""
    from havefun.config import validate_reconstruct
    from havefun.reconstruct import reconstruct
    from reconstruct_helpers import reconstruct_config as _cfg

    run = reconstruct(_cfg(hand_subject, tmp_path / "run", "optim.iterations=3", "optim.log_every=1", "loss.tex_carry=0.3",
                           "loss.tex_carry_cos=0.25", "loss.tex_carry_points=256"))
    header = (run / "losses.csv").read_text().splitlines()[0].split(",")
    assert "tex_carry" in header
    for override, msg in (("loss.tex_carry=-1", r"loss.tex_carry must be >= 0, got -1"),
                          ("loss.tex_carry_cos=1.0", r"loss.tex_carry_cos must be in \[0, 1\), got 1.0"),
                          ("loss.tex_carry_points=0", r"loss.tex_carry_points must be >= 1, got 0")):
        with pytest.raises(ValueError, match=msg):
            validate_reconstruct(_cfg(hand_subject, tmp_path / "bad", override))
