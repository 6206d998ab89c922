"""A self-contained HTML viewer for an exported avatar (three.js, no network needed).

``write_viewer("out/avatar.glb")`` writes ``out/avatar.html``: one file with three.js, its
GLTFLoader and OrbitControls inlined (the ES modules are embedded and linked through blob URLs,
so the page works from ``file://`` as well as from a local server) and, by default, the GLB itself
(base64). It plays the GLB's animation clips, picked from a drop-down, with orbit controls.

three.js ships with the package: ``havefun/export/three/`` holds the files of the npm package
``three`` that the viewer's module graph needs, verbatim, with its MIT licence (the version pinned in
``web/package.json``; ``python -m havefun.export --vendor-three web/node_modules/three`` refreshes
the copy). So ``pip install`` brings everything the viewer needs: no node, npm or CDN. ``three_dir``
or ``$HAVEFUN_THREE_DIR`` point at another local ``three`` package instead.

Test hooks (used by ``web/render_glb.mjs``): ``?test`` disables the render loop, and
``window.__hf`` exposes ``{ready, error, clips, skinnedMeshes, morphTargets, bones,
renderAt(clipIndex, time) -> {coverage, thumb}}``.
"""

from __future__ import annotations

import base64
import html
import json
import os
import re
import shutil
from pathlib import Path
from typing import Optional

from havefun.io import atomic_path

__all__ = ["find_three", "three_version", "write_viewer", "ThreeNotFoundError", "VENDORED_THREE"]

VENDORED_THREE = Path(__file__).resolve().parent / "three"  # the copy of three.js that ships with the package

_ENTRIES = {
    "three": "build/three.module.js",
    "gltf": "examples/jsm/loaders/GLTFLoader.js",
    "orbit": "examples/jsm/controls/OrbitControls.js",
}
_SPEC = re.compile(r"""((?:^|[;\n}])\s*(?:import|export)\b[^;'"`]*?\bfrom\s*)(['"])([^'"\n]+)\2""")
_BARE_IMPORT = re.compile(r"""((?:^|[;\n}])\s*import\s*)(['"])([^'"\n]+)\2""")


class ThreeNotFoundError(FileNotFoundError):
    """No local three.js package was found."""


def find_three(three_dir=None) -> Path:
    """The root of a local ``three`` npm package (the folder holding ``build/three.module.js``):
    ``three_dir``, else ``$HAVEFUN_THREE_DIR``, else the copy shipped in the package
    (:data:`VENDORED_THREE`).

    Raises:
        ThreeNotFoundError: the folder named by ``three_dir`` / ``$HAVEFUN_THREE_DIR`` is no
            ``three`` package, or the shipped copy is missing (a broken install).
    """
    if three_dir is not None:
        c, what = Path(three_dir), "three_dir"
    elif os.environ.get("HAVEFUN_THREE_DIR"):
        c, what = Path(os.environ["HAVEFUN_THREE_DIR"]), "$HAVEFUN_THREE_DIR"
    else:
        c, what = VENDORED_THREE, "the package's copy"
    if (c / _ENTRIES["three"]).is_file() and (c / _ENTRIES["gltf"]).is_file():
        return c
    hint = ("reinstall havefun (pip install -e .): the package ships three.js in havefun/export/three"
            if c == VENDORED_THREE else "point it at a `three` npm package folder (e.g. web/node_modules/three after `npm ci --prefix web`)")
    raise ThreeNotFoundError(f"find_three(): {what} {c} holds no three.js ({_ENTRIES['three']} and {_ENTRIES['gltf']}); {hint}")


def three_version(root) -> str:
    """The version in a ``three`` package folder's ``package.json`` ("unknown" without one)."""
    try:
        return str(json.loads((Path(root) / "package.json").read_text(encoding="utf-8"))["version"])
    except (OSError, ValueError, KeyError):
        return "unknown"


def _resolve(root: Path, spec: str, importer: Path) -> Path:
    if spec == "three":
        return root / _ENTRIES["three"]
    if spec.startswith("three/addons/"):
        return root / "examples" / "jsm" / spec[len("three/addons/"):]
    if spec.startswith("three/examples/"):
        return root / spec[len("three/"):]
    if spec.startswith("."):
        return (importer.parent / spec).resolve()
    raise ValueError(f"write_viewer(): cannot resolve the module {spec!r} imported by {importer}")


def _module_graph(root: Path) -> tuple[list[Path], dict[Path, str], dict[Path, list[tuple[str, Path]]]]:
    """The ES modules the viewer imports, from ``root``: (paths in dependency order, their sources,
    their imports ``[(specifier, path)]``)."""
    root = root.resolve()
    order: list[Path] = []
    texts: dict[Path, str] = {}
    deps: dict[Path, list[tuple[str, Path]]] = {}

    def visit(p: Path, stack: tuple = ()) -> None:
        if p in texts:
            return
        if p in stack:
            raise ValueError(f"write_viewer(): circular import through {p}")
        if not p.is_file():
            raise ThreeNotFoundError(f"write_viewer(): the three.js module {p} is missing (an incomplete three package in {root})")
        src = p.read_text(encoding="utf-8")
        found = []
        for rx in (_SPEC, _BARE_IMPORT):
            for m in rx.finditer(src):
                found.append((m.group(3), _resolve(root, m.group(3), p)))
        deps[p] = found
        for _, q in found:
            visit(q, stack + (p,))
        texts[p] = src
        order.append(p)

    for v in _ENTRIES.values():
        visit((root / v).resolve())
    return order, texts, deps


def _bundle(root: Path) -> tuple[list[dict], dict[str, int]]:
    """Embed the module graph: ``[{b64, deps: {placeholder: module index}}]`` in dependency order."""
    root = root.resolve()
    order, texts, _ = _module_graph(root)
    index = {p: i for i, p in enumerate(order)}
    mods = []
    for p in order:
        src = texts[p]
        ph = {}

        def sub(m, p=p):
            spec = m.group(3)
            q = _resolve(root, spec, p)
            key = f"__HFMOD_{index[q]}__"
            ph[key] = index[q]
            return f"{m.group(1)}{m.group(2)}{key}{m.group(2)}"

        src = _SPEC.sub(sub, src)
        src = _BARE_IMPORT.sub(sub, src)
        mods.append({"name": p.name, "b64": base64.b64encode(src.encode("utf-8")).decode("ascii"), "deps": ph})
    return mods, {k: index[(root / v).resolve()] for k, v in _ENTRIES.items()}


def vendor_three(src, dst=None) -> list[Path]:
    """Copy what the viewer needs from the ``three`` npm package at ``src`` into ``dst`` (default
    :data:`VENDORED_THREE`), verbatim and in the package's layout: the modules of the viewer's import
    graph, ``LICENSE`` and ``package.json``. Files of ``dst`` that are no longer needed are removed.

    Returns:
        the files written, relative to ``dst``.
    """
    src = Path(src).resolve()
    dst = Path(dst) if dst is not None else VENDORED_THREE
    order, _, _ = _module_graph(src)
    rels = [p.relative_to(src) for p in order] + [Path("LICENSE"), Path("package.json")]
    for rel in rels:
        (dst / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src / rel, dst / rel)
    keep = {dst / r for r in rels} | {dst / "README.md"}
    for f in sorted(dst.rglob("*"), reverse=True):
        if f.is_file() and f not in keep:
            f.unlink()
        elif f.is_dir() and not any(f.iterdir()):
            f.rmdir()
    return rels


_APP = r"""
import * as THREE from '__HFENTRY_three__';
import { GLTFLoader } from '__HFENTRY_gltf__';
import { OrbitControls } from '__HFENTRY_orbit__';

const params = new URLSearchParams(location.search);
const TEST = params.has('test');
const status = document.getElementById('status');
const select = document.getElementById('clip');
const canvas = document.getElementById('view');
const W = TEST ? 256 : window.innerWidth, H = TEST ? 256 : window.innerHeight - 48;
window.__hf = { ready: false, error: null };

const renderer = new THREE.WebGLRenderer({ canvas, antialias: !TEST, preserveDrawingBuffer: true });
renderer.setPixelRatio(TEST ? 1 : window.devicePixelRatio);
renderer.setSize(W, H, !TEST);
renderer.outputColorSpace = THREE.SRGBColorSpace;
const scene = new THREE.Scene();
scene.background = new THREE.Color(1, 1, 1);
scene.add(new THREE.HemisphereLight(0xffffff, 0x777777, 1.6));
const key = new THREE.DirectionalLight(0xffffff, 1.4); key.position.set(0.4, 0.7, 1.0); scene.add(key);
const fill = new THREE.DirectionalLight(0xffffff, 0.5); fill.position.set(-0.6, 0.3, -0.8); scene.add(fill);
const camera = new THREE.PerspectiveCamera(30, W / H, 0.01, 100);
const controls = new OrbitControls(camera, canvas);
let last = performance.now();
let mixer = null, clips = [], current = null, playing = true;

function b64ToBuffer(b64) {
  const bin = atob(b64); const out = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
  return out.buffer;
}

function play(i) {
  if (!mixer || !clips.length) return;
  mixer.stopAllAction();
  current = mixer.clipAction(clips[i]); current.reset().play();
  status.textContent = `${clips[i].name}: ${clips[i].duration.toFixed(2)} s, ${clips.length} clip(s)`;
}

function stats() {
  const gl = renderer.getContext();
  const w = gl.drawingBufferWidth, h = gl.drawingBufferHeight;
  const px = new Uint8Array(w * h * 4);
  gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
  let covered = 0; const N = 32; const thumb = new Array(N * N).fill(0); const cnt = new Array(N * N).fill(0);
  for (let y = 0; y < h; y++) for (let x = 0; x < w; x++) {
    const o = 4 * (y * w + x); const r = px[o], g = px[o + 1], b = px[o + 2];
    if (Math.abs(r - 255) + Math.abs(g - 255) + Math.abs(b - 255) > 24) covered++;
    const c = Math.floor(y * N / h) * N + Math.floor(x * N / w);
    thumb[c] += (r + g + b) / 3; cnt[c]++;
  }
  return { coverage: covered / (w * h), thumb: thumb.map((v, i) => v / Math.max(cnt[i], 1)) };
}

window.__hf.renderAt = (clipIndex, t) => {
  if (clips.length) {
    mixer.stopAllAction();
    const a = mixer.clipAction(clips[clipIndex]); a.reset().play();
    mixer.setTime(t);
  }
  scene.updateMatrixWorld(true);
  renderer.render(scene, camera);
  return stats();
};

function onLoad(gltf) {
  scene.add(gltf.scene);
  clips = gltf.animations;
  mixer = new THREE.AnimationMixer(gltf.scene);
  let skinned = 0, morph = 0, bones = 0;
  gltf.scene.traverse(o => {
    if (o.isSkinnedMesh) { skinned++; bones = o.skeleton.bones.length; o.frustumCulled = false; }
    if (o.morphTargetDictionary) morph = Object.keys(o.morphTargetDictionary).length;
  });
  const box = new THREE.Box3().setFromObject(gltf.scene);
  const c = box.getCenter(new THREE.Vector3()); const size = box.getSize(new THREE.Vector3());
  const r = 0.5 * Math.max(size.x, size.y, size.z);
  const dist = 1.35 * r / Math.tan(THREE.MathUtils.degToRad(camera.fov / 2)) + 0.5 * size.z;
  camera.position.set(c.x, c.y + 0.1 * size.y, c.z + dist); camera.lookAt(c);
  controls.target.copy(c); controls.update();
  clips.forEach((cl, i) => { const o = document.createElement('option'); o.value = i; o.textContent = cl.name; select.appendChild(o); });
  select.onchange = () => play(+select.value);
  if (clips.length) play(0); else status.textContent = 'no animation clips';
  Object.assign(window.__hf, { ready: true, clips: clips.map(c => c.name), durations: clips.map(c => c.duration), skinnedMeshes: skinned, morphTargets: morph, bones });
  if (!TEST) renderer.setAnimationLoop(() => { const now = performance.now(); const dt = (now - last) / 1000; last = now; if (playing && mixer) mixer.update(dt); controls.update(); renderer.render(scene, camera); });
}

function onError(e) { window.__hf.error = String(e && e.message || e); status.textContent = 'error: ' + window.__hf.error; }
document.getElementById('toggle').onclick = () => { playing = !playing; document.getElementById('toggle').textContent = playing ? 'pause' : 'play'; };
const loader = new GLTFLoader();
const embedded = document.getElementById('hf-glb');
try {
  if (embedded) loader.parse(b64ToBuffer(embedded.textContent.trim()), '', onLoad, onError);
  else loader.load(__HF_GLB_URL__, onLoad, undefined, onError);
} catch (e) { onError(e); }
"""

_BOOT = r"""
(function () {
  const mods = JSON.parse(document.getElementById('hf-modules').textContent);
  const entries = JSON.parse(document.getElementById('hf-entries').textContent);
  const dec = new TextDecoder();
  const decode = b64 => { const bin = atob(b64); const u = new Uint8Array(bin.length); for (let i = 0; i < bin.length; i++) u[i] = bin.charCodeAt(i); return dec.decode(u); };
  const urls = [];
  for (const m of mods) {
    let src = decode(m.b64);
    for (const [ph, i] of Object.entries(m.deps)) src = src.split(ph).join(urls[i]);
    urls.push(URL.createObjectURL(new Blob([src], { type: 'text/javascript' })));
  }
  let app = document.getElementById('hf-app').textContent;
  for (const [k, i] of Object.entries(entries)) app = app.split('__HFENTRY_' + k + '__').join(urls[i]);
  import(URL.createObjectURL(new Blob([app], { type: 'text/javascript' }))).catch(e => {
    window.__hf = { ready: false, error: String(e) };
    document.getElementById('status').textContent = 'error: ' + e;
  });
})();
"""


def write_viewer(glb_path, html_path=None, *, three_dir=None, embed: bool = True, title: Optional[str] = None) -> Path:
    """Write the viewer page for ``glb_path`` (default ``<glb stem>.html`` next to it), atomically.

    Args:
        glb_path: the exported GLB.
        html_path: where to write the page.
        three_dir: another local ``three`` npm package (default: the package's copy, see
            :func:`find_three`).
        embed: inline the GLB (base64) so the page is one self-contained file; False loads it by
            its relative name (then the page needs a local HTTP server).
        title: page title (default: the GLB's file name).
    Raises:
        ThreeNotFoundError: ``three_dir`` / ``$HAVEFUN_THREE_DIR`` holds no three.js.
    """
    glb_path = Path(glb_path)
    if not glb_path.is_file():
        raise FileNotFoundError(f"write_viewer(): no GLB at {glb_path}")
    html_path = Path(html_path) if html_path is not None else glb_path.with_suffix(".html")
    root = find_three(three_dir)
    mods, entries = _bundle(root)
    rel = os.path.relpath(glb_path.resolve(), html_path.resolve().parent)
    app = _APP.replace("__HF_GLB_URL__", json.dumps(rel))
    title = title or glb_path.name
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title>",
        '<meta name="viewport" content="width=device-width, initial-scale=1"><link rel="icon" href="data:,">',
        "<style>html,body{margin:0;height:100%;font:14px sans-serif;background:#fff}"
        "#bar{height:48px;display:flex;gap:12px;align-items:center;padding:0 12px;border-bottom:1px solid #ddd}"
        "#view{display:block}</style></head><body>",
        f'<div id="bar"><b>{html.escape(title)}</b><label>clip <select id="clip"></select></label>'
        '<button id="toggle">pause</button><span id="status">loading…</span></div>',
        '<canvas id="view"></canvas>',
        f'<script type="application/json" id="hf-modules">{json.dumps(mods)}</script>',
        f'<script type="application/json" id="hf-entries">{json.dumps(entries)}</script>',
        f'<script type="text/plain" id="hf-app">{app}</script>',
    ]
    if embed:
        parts.append(f'<script type="application/octet-stream" id="hf-glb">{base64.b64encode(glb_path.read_bytes()).decode("ascii")}</script>')
    parts += [f"<script>{_BOOT}</script>", "</body></html>"]
    with atomic_path(html_path) as tmp:
        tmp.write_text("\n".join(parts), encoding="utf-8")
    return html_path


def _main(argv=None) -> None:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m havefun.export", description=__doc__.split("\n\n")[0])
    ap.add_argument("--vendor-three", metavar="THREE_DIR", required=True,
                    help="refresh havefun/export/three from this `three` npm package (e.g. web/node_modules/three)")
    a = ap.parse_args(argv)
    rels = vendor_three(a.vendor_three)
    print(f"three.js {three_version(VENDORED_THREE)}: {len(rels)} files -> {VENDORED_THREE}")
