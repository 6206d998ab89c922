"""The GLB in the tools people use: the Khronos glTF validator (node) and three.js in headless
Chromium (GLTFLoader + SkinnedMesh + AnimationMixer), through the self-contained viewer page (its
three.js is the copy shipped in the package; tests/export/test_viewer.py checks it is npm's).

Skipped, with the reason and the install commands, when node, Chromium or the npm packages of web/
are missing. CI installs them: ``apt-get install -y chromium nodejs npm`` and ``npm ci --prefix web``.
"""

import json
import shutil

import pytest

from .conftest import node_tools_or_skip, run_node


@pytest.mark.parametrize("which", ["hand_export", "body_export"])
def test_khronos_validator_reports_no_errors(which, request):
    node = node_tools_or_skip("gltf-validator")
    ex = request.getfixturevalue(which)
    r = run_node(node, "validate.mjs", ex["path"])
    reports = json.loads(r.stdout)
    rep = reports[0]
    assert rep["numErrors"] == 0, rep["messages"]
    assert rep["numWarnings"] == 0, rep["messages"]
    info = rep["info"]
    assert info["hasSkins"] and info["hasTextures"] and info["animationCount"] == len(ex["motions"])
    assert info["hasMorphTargets"] == (ex["mesh"].E is not None)
    assert info["totalVertexCount"] == ex["summary"].num_vertices
    assert r.returncode == 0


def test_validator_catches_a_broken_file(tmp_path, hand_export):
    node = node_tools_or_skip("gltf-validator")
    data = bytearray(hand_export["path"].read_bytes())
    bad = tmp_path / "broken.glb"
    bad.write_bytes(bytes(data[: len(data) // 2]))  # truncated
    r = run_node(node, "validate.mjs", bad)
    assert r.returncode == 1 and json.loads(r.stdout)[0]["numErrors"] > 0


@pytest.fixture(scope="module")
def chromium():
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("chromium is not installed (Debian: apt-get install -y chromium)")
    return exe


def test_avatar_renders_and_animates_in_a_browser(chromium, body_export, tmp_path):
    """The viewer page (the package's three.js inlined) loads the GLB in headless Chromium: one skinned mesh with
    the model's bones, 52 morph targets and the clips; the frame is non-empty and changes with the
    animation time."""
    from havefun.export import write_viewer

    node = node_tools_or_skip("playwright-core")
    html = write_viewer(body_export["path"], tmp_path / "body.html")
    r = run_node(node, "render_glb.mjs", html, "--clip", "0", "--times", "0,0.55", "--out", tmp_path / "shots", "--chromium", chromium, timeout=150)
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["ready"], res
    assert res["error"] is None
    assert res["skinnedMeshes"] == 1 and res["bones"] == body_export["mesh"].model.num_joints
    assert res["morphTargets"] == 52
    assert res["clips"] == [m.name for m in body_export["motions"]]
    cov = [f["coverage"] for f in res["frames"]]
    assert min(cov) > 0.02, res  # the avatar is on screen
    assert res["diff"] > 0.5, res  # and walks: the two times differ
    assert (tmp_path / "shots" / "frame_0.png").is_file()
