"""Shared fixtures of the export tests: avatars built from the Anny templates, exported once per session.

* ``hand_export``: the hand template with a procedural colour field (so the texture is baked into an
  xatlas atlas), clips fist + count.
* ``body_export``: the body template with a procedural UV texture (its own UVs), expression
  blendshapes as morph targets, clips walk + talk (talk drives the morph weights).
* ``smplx_export``: the synthetic SMPL-X template (a non-zero canonical pose: the A-pose is the
  bind pose), clips walk + wave.
"""

import os
import shutil
import subprocess
from pathlib import Path

import pytest
import torch

os.environ.setdefault("ANNY_CACHE_DIR", "/tmp/anny_cache")

WEB = Path(__file__).resolve().parents[2] / "web"


def color_field(p: torch.Tensor) -> torch.Tensor:
    """A smooth procedural colour of canonical position (stands in for the texture field)."""
    return torch.stack([(p[:, 0] * 40).sin() * 0.4 + 0.5, (p[:, 1] * 30).cos() * 0.4 + 0.5, (p[:, 2] * 50).sin() * 0.3 + 0.4], -1)


def procedural_texture(res: int = 256) -> torch.Tensor:
    y, x = torch.meshgrid(torch.linspace(0, 1, res), torch.linspace(0, 1, res), indexing="ij")
    return torch.stack([x, y, 0.5 + 0.5 * torch.sin(20 * x) * torch.cos(20 * y)], -1)


def _short(m, step=3):
    from havefun.motion import Motion

    sl = slice(0, m.num_frames, step)
    e = None if m.expression is None else m.expression[sl]
    return Motion(m.name, m.fps / step, m.joint_names, m.poses[sl], m.transl[sl], e, m.expression_names if e is not None else [])


@pytest.fixture(scope="session")
def hand_model():
    from havefun.body import load_model

    return load_model("hand")


@pytest.fixture(scope="session")
def body_model():
    from havefun.body import load_model

    return load_model("body")


@pytest.fixture(scope="session")
def hand_export(tmp_path_factory, hand_model):
    from havefun.export import export_glb, resolve_texture
    from havefun.motion import DrivableMesh, builtin_motion

    out = tmp_path_factory.mktemp("hand")
    mesh = DrivableMesh.from_template(hand_model, color_fn=color_field, name="hand")
    motions = [_short(builtin_motion(n, hand_model)) for n in ("fist", "count")]
    baked = resolve_texture(mesh, 256)
    summary = export_glb(mesh, out / "hand.glb", motions, baked=baked)
    return dict(dir=out, mesh=mesh, motions=motions, baked=baked, summary=summary, path=summary.path)


@pytest.fixture(scope="session")
def body_export(tmp_path_factory, body_model):
    from havefun.export import export_glb, resolve_texture
    from havefun.motion import DrivableMesh, builtin_motion

    out = tmp_path_factory.mktemp("body")
    shape = torch.tensor([0.3, 0.5, 0.6, 0.4, 0.55, 0.5])
    mesh = DrivableMesh.from_template(body_model, shape, texture=procedural_texture(), name="body")
    motions = [_short(builtin_motion(n, body_model, shape), 4) for n in ("walk", "talk")]
    baked = resolve_texture(mesh)
    summary = export_glb(mesh, out / "body.glb", motions, baked=baked)
    return dict(dir=out, mesh=mesh, motions=motions, baked=baked, summary=summary, path=summary.path)


@pytest.fixture(scope="session")
def smplx_export(tmp_path_factory, synthetic_model_dir):
    """The synthetic SMPL-X template (canonical A-pose = bind pose, its own UVs), clips walk + wave."""
    from havefun.body import load_model
    from havefun.export import export_glb, resolve_texture
    from havefun.motion import DrivableMesh, builtin_motion

    model = load_model("body", backend="smplx", model_dir=synthetic_model_dir)
    out = tmp_path_factory.mktemp("smplx")
    shape = torch.linspace(-1.0, 1.0, model.num_shape)
    mesh = DrivableMesh.from_template(model, shape, texture=procedural_texture(64), name="smplx")
    motions = [_short(builtin_motion(n, model, shape), 4) for n in ("walk", "wave")]
    baked = resolve_texture(mesh)
    summary = export_glb(mesh, out / "smplx.glb", motions, baked=baked)
    return dict(dir=out, mesh=mesh, motions=motions, baked=baked, summary=summary, path=summary.path)


def node_tools_or_skip(*packages: str) -> str:
    """The node executable, or skip with the reason and the commands that install what is missing."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed (Debian: apt-get install -y nodejs npm; then `npm ci --prefix web`)")
    missing = [p for p in packages if not (WEB / "node_modules" / p / "package.json").is_file()]
    if missing:
        pytest.skip(f"npm packages {missing} are not installed in web/ (run `npm ci --prefix web`)")
    return node


def run_node(node: str, script: str, *args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([node, str(WEB / script), *map(str, args)], cwd=WEB, capture_output=True, text=True, timeout=timeout)
