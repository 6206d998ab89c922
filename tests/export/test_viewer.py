"""The viewer's three.js ships with the package (havefun/export/three): found without npm, complete,
the version web/package.json pins, byte-identical to the npm package where that is installed."""

import base64
import json
from pathlib import Path

import pytest

from havefun.export import ThreeNotFoundError, find_three, three_version, write_viewer
from havefun.export.viewer import _ENTRIES, VENDORED_THREE, _module_graph, vendor_three

WEB = Path(__file__).resolve().parents[2] / "web"


def test_the_package_ships_three_and_it_is_found_without_npm(monkeypatch):
    monkeypatch.delenv("HAVEFUN_THREE_DIR", raising=False)
    assert find_three() == VENDORED_THREE
    pinned = json.loads((WEB / "package.json").read_text())["dependencies"]["three"]
    assert three_version(VENDORED_THREE) == pinned
    assert "MIT License" in (VENDORED_THREE / "LICENSE").read_text()
    order, _, deps = _module_graph(VENDORED_THREE)
    names = sorted(p.relative_to(VENDORED_THREE.resolve()).as_posix() for p in order)
    assert names == sorted([
        "build/three.core.js", "build/three.module.js", "examples/jsm/controls/OrbitControls.js",
        "examples/jsm/loaders/GLTFLoader.js", "examples/jsm/utils/BufferGeometryUtils.js", "examples/jsm/utils/SkeletonUtils.js",
    ])
    # every import resolves inside the copy: nothing is fetched from the network
    for imports in deps.values():
        for spec, path in imports:
            assert not spec.startswith(("http:", "https:", "//")), spec
            assert path.is_file() and VENDORED_THREE.resolve() in path.parents


def test_the_page_inlines_the_shipped_modules(tmp_path, monkeypatch):
    monkeypatch.delenv("HAVEFUN_THREE_DIR", raising=False)
    glb = tmp_path / "a.glb"
    glb.write_bytes(b"glTF-not-really")  # write_viewer embeds the bytes; the browser test loads a real one
    page = write_viewer(glb).read_text()
    mods = json.loads(page.split('id="hf-modules">', 1)[1].split("</script>", 1)[0])
    entries = json.loads(page.split('id="hf-entries">', 1)[1].split("</script>", 1)[0])
    assert {m["name"] for m in mods} >= {"three.core.js", "three.module.js", "GLTFLoader.js", "OrbitControls.js"}
    assert set(entries) == set(_ENTRIES)
    core = next(m for m in mods if m["name"] == "three.core.js")
    assert base64.b64decode(core["b64"]) == (VENDORED_THREE / "build" / "three.core.js").read_bytes()
    assert base64.b64encode(b"glTF-not-really").decode() in page


def test_a_folder_without_three_is_an_error_naming_it(tmp_path, monkeypatch):
    with pytest.raises(ThreeNotFoundError, match="three_dir .*holds no three.js"):
        find_three(tmp_path)
    monkeypatch.setenv("HAVEFUN_THREE_DIR", str(tmp_path))
    with pytest.raises(ThreeNotFoundError, match=r"\$HAVEFUN_THREE_DIR"):
        find_three()
    monkeypatch.setenv("HAVEFUN_THREE_DIR", str(VENDORED_THREE))
    assert find_three() == VENDORED_THREE


def test_vendoring_copies_the_graph_verbatim_and_drops_stale_files(tmp_path):
    dst = tmp_path / "three"
    (dst / "examples" / "old").mkdir(parents=True)
    (dst / "examples" / "old" / "Stale.js").write_text("//")
    rels = vendor_three(VENDORED_THREE, dst)
    assert not (dst / "examples" / "old").exists()
    assert sorted(p.relative_to(dst).as_posix() for p in dst.rglob("*") if p.is_file()) == sorted(r.as_posix() for r in rels)
    for r in rels:
        assert (dst / r).read_bytes() == (VENDORED_THREE / r).read_bytes()
    assert find_three(dst) == dst and three_version(dst) == three_version(VENDORED_THREE)


def test_the_copy_is_the_npm_package():
    npm = WEB / "node_modules" / "three"
    if not (npm / "package.json").is_file():
        pytest.skip("web/node_modules/three is not installed (npm ci --prefix web): nothing to compare the shipped copy with")
    for f in VENDORED_THREE.rglob("*"):
        if f.is_file() and f.name != "README.md":
            rel = f.relative_to(VENDORED_THREE)
            assert f.read_bytes() == (npm / rel).read_bytes(), f"{rel} differs from web/node_modules/three: python -m havefun.export --vendor-three web/node_modules/three"
