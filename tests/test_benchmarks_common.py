"""benchmarks/_common.py (docs/PERFORMANCE.md blocks, timing helper) and a smoke run of benchmarks/raster.py.

No test asserts a time: the benchmark figures are printed and written by the scripts, never checked.
"""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest
import torch

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
PERF_MD = BENCH.parent / "docs" / "PERFORMANCE.md"
if str(BENCH) not in sys.path:
    sys.path.insert(0, str(BENCH))

import _common  # noqa: E402
from _common import median_ms, write_block, write_section_blocks  # noqa: E402

SCRIPTS = ["raster", "dmtet", "hashgrid", "reconstruct", "guidance", "animate", "raster_nvdiffrast", "profile_iteration", "voids"]  # the order of the sections

DOC = """# Performance

Top paragraph.

## Alpha (`benchmarks/alpha.py`)

<!-- alpha:intro:begin -->
alpha intro
<!-- alpha:intro:end -->

<!-- alpha:cpu:begin -->
### CPU

| a | 1.00 |
<!-- alpha:cpu:end -->

## Beta (`benchmarks/beta.py`)

<!-- beta:cuda:begin -->
beta gpu 2.00
<!-- beta:cuda:end -->
"""


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"benchmarks_{name}", BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _blocks(doc: str) -> dict[str, str]:
    return dict(re.findall(r"<!-- (\S+):begin -->\n(.*?)\n<!-- \1:end -->", doc, flags=re.S))


@pytest.fixture
def doc(tmp_path):
    p = tmp_path / "PERF.md"
    p.write_text(DOC)
    return p


def test_write_block_replaces_only_its_block(doc):
    write_block("alpha:cpu", "### CPU\n\nnew table\n", doc, section="Alpha (`benchmarks/alpha.py`)")
    assert doc.read_text() == DOC.replace("| a | 1.00 |", "new table")


def test_write_block_appends_a_missing_block_at_the_end_of_its_section(doc):
    write_block("alpha:cuda", "gpu figures", doc, section="Alpha (`benchmarks/alpha.py`)")
    text = doc.read_text()
    i, j = text.index("<!-- alpha:cuda:begin -->"), text.index("## Beta")
    assert text.index("<!-- alpha:cpu:end -->") < i < j
    assert text[i:j] == "<!-- alpha:cuda:begin -->\ngpu figures\n<!-- alpha:cuda:end -->\n\n"
    assert text.replace("<!-- alpha:cuda:begin -->\ngpu figures\n<!-- alpha:cuda:end -->\n\n", "") == DOC


def test_write_block_first_puts_a_missing_block_under_the_heading(doc):
    write_block("beta:intro", "beta intro", doc, section="Beta (`benchmarks/beta.py`)", first=True)
    text = doc.read_text()
    assert "## Beta (`benchmarks/beta.py`)\n\n<!-- beta:intro:begin -->\nbeta intro\n<!-- beta:intro:end -->\n\n<!-- beta:cuda:begin -->" in text
    assert _blocks(text) == {**_blocks(DOC), "beta:intro": "beta intro"}


def test_write_block_creates_a_missing_section_and_file(doc, tmp_path):
    write_block("gamma:cpu", "gamma", doc, section="Gamma (`benchmarks/gamma.py`)")
    text = doc.read_text()
    assert text.startswith(DOC.rstrip("\n"))
    assert text.endswith("\n\n## Gamma (`benchmarks/gamma.py`)\n\n<!-- gamma:cpu:begin -->\ngamma\n<!-- gamma:cpu:end -->\n")
    fresh = tmp_path / "sub" / "new.md"
    write_block("gamma:cpu", "gamma", fresh, section="Gamma")
    assert fresh.read_text() == "# Performance\n\n## Gamma\n\n<!-- gamma:cpu:begin -->\ngamma\n<!-- gamma:cpu:end -->\n"


def test_write_block_is_atomic(doc, monkeypatch):
    write_block("alpha:cpu", "x", doc, section="Alpha (`benchmarks/alpha.py`)")
    assert sorted(p.name for p in doc.parent.iterdir()) == ["PERF.md"]  # no temp file left
    before = doc.read_text()

    def broken_write(self, data, *a, **k):  # a write that dies half-way
        with open(self, "w") as f:
            f.write(data[:10])
        raise OSError("disk full")

    monkeypatch.setattr(Path, "write_text", broken_write)
    with pytest.raises(OSError, match="disk full"):
        write_block("alpha:cpu", "y", doc, section="Alpha (`benchmarks/alpha.py`)")
    monkeypatch.undo()
    assert doc.read_text() == before
    assert sorted(p.name for p in doc.parent.iterdir()) == ["PERF.md"]


def test_write_block_refuses_unpaired_markers(doc):
    doc.write_text(DOC.replace("<!-- alpha:cpu:end -->\n", ""))
    with pytest.raises(ValueError, match=r"PERF\.md has 1 '<!-- alpha:cpu:begin -->' and 0"):
        write_block("alpha:cpu", "x", doc, section="Alpha (`benchmarks/alpha.py`)")


def test_write_section_blocks_keeps_the_other_device(doc):
    write_section_blocks("alpha", "Alpha", "new intro", "cuda", "gpu table", doc)
    b = _blocks(doc.read_text())
    assert b["alpha:intro"] == "new intro"
    assert b["alpha:cpu"] == _blocks(DOC)["alpha:cpu"]
    assert b["alpha:cuda"] == "### CUDA\n\ngpu table"
    assert b["beta:cuda"] == _blocks(DOC)["beta:cuda"]


@pytest.mark.parametrize("iters", [0, -1, 1.5, True, "3"])
def test_median_ms_validates_iters(iters):
    with pytest.raises(ValueError, match="median_ms: iters must be an int >= 1"):
        median_ms(lambda: None, "cpu", 0, iters)


def test_median_ms_validates_warmup():
    with pytest.raises(ValueError, match="median_ms: warmup must be an int >= 0, got -1"):
        median_ms(lambda: None, "cpu", -1, 3)


def test_median_ms_runs_warmup_plus_iters_with_setup():
    made, seen = [], []

    def setup():
        made.append(len(made))
        return made[-1]

    med, fastest = median_ms(seen.append, "cpu", 2, 3, setup=setup)
    assert seen == made == [0, 1, 2, 3, 4]  # fn gets setup()'s value, warm-up runs included
    assert 0.0 <= fastest <= med


def test_machine_line_names_commit_and_load():
    line = _common.machine_line("cpu", packages=("torch",), load=True)
    assert line.startswith("Machine: ") and f"torch intra-op threads {torch.get_num_threads()}" in line
    assert f"commit {_common.git_commit()};" in line and "load average" in line


def test_committed_performance_md_matches_the_scripts():
    """Each script's section, in order, with the intro the script writes; every block in its own section."""
    text = PERF_MD.read_text()
    heads = [ln for ln in text.splitlines() if ln.startswith("## ")]
    mods = {name: _script(name) for name in SCRIPTS}

    def head(n):  # a TITLE may already end with the script's path
        t = mods[n].TITLE
        return f"## {t}" if t.endswith(f"(`benchmarks/{n}.py`)") else f"## {t} (`benchmarks/{n}.py`)"

    e2e = mods["reconstruct"]  # its second section, --end-to-end's, comes last
    assert heads == [head(n) for n in SCRIPTS] + [f"## {e2e.E2E_SECTION}"]
    blocks = _blocks(text)
    assert blocks["reconstruct_e2e:intro"] == e2e.E2E_INTRO
    keys = re.findall(r"<!-- (\S+):begin -->", text.split(f"## {e2e.E2E_SECTION}")[1])
    assert keys[0] == "reconstruct_e2e:intro" and set(keys) <= {"reconstruct_e2e:intro", "reconstruct_e2e:cuda"}, keys
    for n in SCRIPTS:
        assert blocks[f"{n}:intro"] == mods[n].INTRO
        section = text.split(head(n))[1].split("\n## ")[0]
        keys = re.findall(r"<!-- (\S+):begin -->", section)
        assert keys[0] == f"{n}:intro" and set(keys) <= {f"{n}:intro", f"{n}:cpu", f"{n}:cuda"}, (n, keys)
        for dev in ("cpu", "cuda"):
            if f"{n}:{dev}" in blocks:
                assert blocks[f"{n}:{dev}"].startswith(f"### {dev.upper()}\n\n"), (n, dev)


def test_raster_smoke_writes_only_its_block(tmp_path, capsys):
    raster = _script("raster")
    v, f = raster.uv_sphere(8, 16)
    mesh = tmp_path / "mesh.pt"
    torch.save({"verts": v * 0.5, "faces": f}, mesh)
    perf = tmp_path / "PERFORMANCE.md"
    original = PERF_MD.read_text()
    perf.write_text(original)
    raster.main(["--mesh-file", str(mesh), "--anny-res", "32", "--big-tris", "0", "--batches", "1",
                 "--iters", "1", "--warmup", "0", "--write", "--perf-file", str(perf)])
    assert f"wrote {perf}" in capsys.readouterr().out
    old, new = _blocks(original), _blocks(perf.read_text())
    assert new.keys() == old.keys()
    assert {k: b for k, b in new.items() if k != "raster:cpu"} == {k: b for k, b in old.items() if k != "raster:cpu"}
    rows = [ln for ln in new["raster:cpu"].splitlines() if ln.startswith("| Anny body")]
    assert len(rows) == 1 and f"| Anny body (anny, from file) | {f.shape[0]:,} | 32² | 1 |" in rows[0]
    assert new["raster:cpu"].startswith("### CPU\n\nMachine: ")
    assert PERF_MD.read_text() == original  # the committed file is never touched


def test_voids_smoke_writes_only_its_block(tmp_path, capsys):
    voids = _script("voids")
    perf = tmp_path / "PERFORMANCE.md"
    original = PERF_MD.read_text()
    perf.write_text(original)
    voids.main(["--grids", "24", "--iters", "1", "--warmup", "0", "--write", "--perf-file", str(perf)])
    assert f"wrote {perf}" in capsys.readouterr().err
    old, new = _blocks(original), _blocks(perf.read_text())
    assert {k: b for k, b in new.items() if k != "voids:cpu"} == {k: b for k, b in old.items() if k != "voids:cpu"}
    rows = [ln for ln in new["voids:cpu"].splitlines() if ln.startswith("| anny-")]
    assert [r.split(" | ")[0] for r in rows] == ["| anny-body", "| anny-hand"]
    assert new["voids:cpu"].startswith("### CPU\n\nMachine: ")
    assert PERF_MD.read_text() == original  # the committed file is never touched
