"""The rigged GLB: structure round trip (our reader and trimesh), skinning equivalence with
:func:`havefun.motion.drive`, texture baking, OBJ export."""

import numpy as np
import pytest
import torch

from havefun.export import accessor_data, export_glb, export_obj, read_glb, read_obj, split_uv_seams, top_k_weights
from havefun.motion import drive
from havefun.motion.rotations import quat_to_matrix

from .conftest import color_field


def _prim(doc):
    return doc["meshes"][0]["primitives"][0]


@pytest.mark.parametrize("which", ["hand_export", "body_export", "smplx_export"])
def test_structure_round_trip(which, request):
    ex = request.getfixturevalue(which)
    model, summary = ex["mesh"].model, ex["summary"]
    doc, blob = read_glb(ex["path"])
    assert doc["asset"]["version"] == "2.0"
    J = model.num_joints
    skin = doc["skins"][0]
    assert len(skin["joints"]) == J == summary.num_joints
    assert [doc["nodes"][j]["name"] for j in skin["joints"]] == model.joint_names
    prim = _prim(doc)
    pos = accessor_data(doc, blob, prim["attributes"]["POSITION"])
    assert pos.shape == (summary.num_vertices, 3) and summary.num_vertices >= model.num_verts
    w = accessor_data(doc, blob, prim["attributes"]["WEIGHTS_0"])
    jt = accessor_data(doc, blob, prim["attributes"]["JOINTS_0"])
    np.testing.assert_allclose(w.astype(np.float64).sum(1), 1.0, atol=1e-6)
    assert w.min() >= 0 and jt.max() < J and jt.dtype == np.uint8
    n = accessor_data(doc, blob, prim["attributes"]["NORMAL"])
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    uv = accessor_data(doc, blob, prim["attributes"]["TEXCOORD_0"])
    assert uv.min() >= 0 and uv.max() <= 1
    idx = accessor_data(doc, blob, prim["indices"])
    assert idx.size == 3 * model.faces.shape[0] and idx.max() < summary.num_vertices
    assert [a["name"] for a in doc["animations"]] == [m.name for m in ex["motions"]] == summary.clips
    if model.num_expr:
        assert len(prim["targets"]) == model.num_expr == summary.num_morph_targets
        assert doc["meshes"][0]["extras"]["targetNames"] == model.expression_names
    else:
        assert "targets" not in prim
    import imageio.v3 as iio

    img = doc["images"][0]
    bv = doc["bufferViews"][img["bufferView"]]
    png = iio.imread(blob[bv["byteOffset"]: bv["byteOffset"] + bv["byteLength"]], extension=".png")
    assert png.shape == tuple(ex["baked"].image.shape)


def test_trimesh_reads_it(hand_export):
    import trimesh

    scene = trimesh.load(hand_export["path"], process=False)
    geoms = list(scene.geometry.values()) if hasattr(scene, "geometry") else [scene]
    assert len(geoms) == 1
    assert geoms[0].vertices.shape[0] == hand_export["summary"].num_vertices
    assert geoms[0].faces.shape[0] == hand_export["mesh"].faces.shape[0]


def _gltf_skin(doc, blob, anim_index, frame):
    """Pose the GLB's mesh at ``frame`` of animation ``anim_index`` the way a glTF viewer does."""
    nodes = doc["nodes"]
    skin = doc["skins"][0]
    local = {}
    for i, nd in enumerate(nodes):
        local[i] = [np.array(nd.get("translation", [0.0, 0, 0]), np.float64), np.array(nd.get("rotation", [0.0, 0, 0, 1]), np.float64)]
    prim = _prim(doc)
    n_t = len(prim.get("targets", []))
    morph = np.zeros(n_t)
    anim = doc["animations"][anim_index]
    for ch in anim["channels"]:
        s = anim["samplers"][ch["sampler"]]
        out = accessor_data(doc, blob, s["output"]).astype(np.float64)
        tgt = ch["target"]
        if tgt["path"] == "weights":
            morph = out.reshape(-1, n_t)[frame]
        else:
            local[tgt["node"]][0 if tgt["path"] == "translation" else 1] = out[frame]
    parent = {c: i for i, nd in enumerate(nodes) for c in nd.get("children", [])}
    glob = {}

    def world(i):
        if i not in glob:
            t, q = local[i]
            m = np.eye(4)
            m[:3, :3] = quat_to_matrix(torch.from_numpy(q)).numpy()
            m[:3, 3] = t
            glob[i] = world(parent[i]) @ m if i in parent else m
        return glob[i]

    ibm = accessor_data(doc, blob, skin["inverseBindMatrices"]).astype(np.float64).reshape(-1, 4, 4).transpose(0, 2, 1)
    jm = np.stack([world(j) @ ibm[k] for k, j in enumerate(skin["joints"])])
    pos = accessor_data(doc, blob, prim["attributes"]["POSITION"]).astype(np.float64)
    for k, t in enumerate(prim.get("targets", [])):
        if morph[k]:
            pos = pos + morph[k] * accessor_data(doc, blob, t["POSITION"])
    jt = accessor_data(doc, blob, prim["attributes"]["JOINTS_0"]).astype(np.int64)
    w = accessor_data(doc, blob, prim["attributes"]["WEIGHTS_0"]).astype(np.float64)
    blend = np.einsum("vk,vkij->vij", w, jm[jt])
    return np.einsum("vij,vj->vi", blend[:, :3, :3], pos) + blend[:, :3, 3]


@pytest.mark.parametrize("which", ["hand_export", "body_export", "smplx_export"])
def test_skinning_matches_drive(which, request):
    """A glTF viewer's skinning of the GLB (node hierarchy, inverse bind matrices, top-4 weights,
    morph targets) equals drive() with the same top-4 weights, frame by frame."""
    ex = request.getfixturevalue(which)
    mesh, doc_blob = ex["mesh"], read_glb(ex["path"])
    doc, blob = doc_blob
    src_v, _, _ = split_uv_seams(mesh.faces, ex["baked"].face_uv)
    jk, wk = top_k_weights(mesh.W.numpy(), 4)
    W4 = torch.zeros_like(mesh.W)
    W4.scatter_add_(1, torch.from_numpy(jk), torch.from_numpy(wk))
    for a, motion in enumerate(ex["motions"]):
        ours = drive(mesh.verts, W4, mesh.model, mesh.shape, motion, mesh.E)
        for f in (0, motion.num_frames // 2, motion.num_frames - 1):
            theirs = _gltf_skin(doc, blob, a, f)
            np.testing.assert_allclose(theirs, ours[f].numpy()[src_v], atol=2e-5, err_msg=f"{motion.name} frame {f}")
    # the talk clip's morph weights are the motion's expressions
    if mesh.E is not None and ex["motions"][1].expression is not None:
        anim = doc["animations"][1]
        ch = [c for c in anim["channels"] if c["target"]["path"] == "weights"][0]
        w = accessor_data(doc, blob, anim["samplers"][ch["sampler"]]["output"]).reshape(-1, mesh.E.shape[2])
        np.testing.assert_allclose(w, ex["motions"][1].expression.numpy(), atol=1e-7)


def test_top_k_weights_and_seams():
    W = np.array([[0.1, 0.2, 0.3, 0.25, 0.15], [1.0, 0, 0, 0, 0], [0, 0, 0, 0, 0]])
    j, w = top_k_weights(W, 4)
    assert j[0].tolist() == [2, 3, 1, 4]
    np.testing.assert_allclose(w[0], np.array([0.3, 0.25, 0.2, 0.15]) / 0.9, atol=1e-7)
    assert j[1].tolist() == [0, 0, 0, 0] and w[1].tolist() == [1.0, 0, 0, 0]
    assert w[2].tolist() == [1.0, 0, 0, 0]  # no weight at all: bound to joint 0
    np.testing.assert_allclose(w.astype(np.float64).sum(1), 1.0, atol=1e-7)
    faces = torch.tensor([[0, 1, 2], [2, 1, 3]])
    face_uv = torch.tensor([[0, 1, 2], [4, 1, 3]])  # vertex 2 has two UVs (a seam)
    src_v, src_t, nf = split_uv_seams(faces, face_uv)
    assert len(src_v) == 5
    assert (src_v[nf] == faces.numpy()).all() and (src_t[nf] == face_uv.numpy()).all()


def test_baked_texture_reproduces_the_colour_field(hand_export):
    """Sampling the baked atlas at each vertex's UV gives the colour field at that vertex."""
    from havefun.render import sample_texture

    mesh, baked = hand_export["mesh"], hand_export["baked"]
    corner_uv = baked.uv[baked.face_uv.reshape(-1)]
    corner_v = mesh.faces.reshape(-1)
    got = sample_texture(baked.image, corner_uv[None, None])[0, 0]
    want = color_field(mesh.verts[corner_v])
    err = (got - want).abs()
    assert float(err.mean()) < 0.01 and float(err.quantile(0.99)) < 0.08
    assert baked.uv.min() >= 0 and baked.uv.max() <= 1 and baked.image.shape == (256, 256, 3)


@pytest.mark.parametrize("device", ["cpu"] + (["cuda"] if torch.cuda.is_available() else []))
def test_bake_on_device(hand_model, device):
    """Baking runs on the mesh's device (the rasterizer follows the tensors) and agrees with the CPU."""
    from havefun.export import bake_texture

    verts, _ = hand_model.template()
    uv, face_uv = hand_model.uv, hand_model.face_uv
    ref = bake_texture(verts, hand_model.faces, uv, face_uv, color_field, 64)
    got = bake_texture(verts.to(device), hand_model.faces.to(device), uv.to(device), face_uv.to(device), color_field, 64)
    assert got.shape == (64, 64, 3) and got.device.type == "cpu"
    torch.testing.assert_close(got, ref, atol=1e-4, rtol=0)


def test_obj_export(tmp_path, hand_export):
    mesh, baked = hand_export["mesh"], hand_export["baked"]
    files = export_obj(mesh, tmp_path / "hand.obj", baked=baked)
    assert set(files) == {"obj", "mtl", "png"} and all(p.is_file() for p in files.values())
    o = read_obj(files["obj"])
    assert o["v"].shape == (mesh.num_verts, 3) and o["f"].shape == tuple(mesh.faces.shape)
    np.testing.assert_allclose(o["v"], mesh.verts.numpy(), atol=1e-6)
    assert (o["f"] == mesh.faces.numpy()).all() and (o["ft"] == baked.face_uv.numpy()).all()
    np.testing.assert_allclose(o["vt"], baked.uv.numpy(), atol=1e-6)
    assert "map_Kd hand.png" in files["mtl"].read_text()
    with pytest.raises(ValueError, match="must end in .obj"):
        export_obj(mesh, tmp_path / "hand.ob", baked=baked)


def test_export_errors(tmp_path, hand_export):
    with pytest.raises(TypeError, match="motions must be havefun.motion.Motion objects"):
        export_glb(hand_export["mesh"], tmp_path / "x.glb", [hand_export["motions"][0].poses], baked=hand_export["baked"])
    with pytest.raises(ValueError, match="not a glTF 2.0 binary"):
        (tmp_path / "bad.glb").write_bytes(b"\0" * 32)
        read_glb(tmp_path / "bad.glb")
