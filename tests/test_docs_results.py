"""The README's and docs/RESULTS.md's results are generated from the committed tables (docs/results/,
copied there from a run by ``python -m havefun.tables table=publish``), never hand-written: the blocks
between the markers must be what those tables give, so they cannot go stale against them."""

from pathlib import Path

import pytest

from havefun.tables import _read_csv, generated_block, readme_block, reading, seed_spread, seed_sentences

ROOT = Path(__file__).resolve().parents[1]
TABLES = ROOT / "docs" / "results"


def _published():
    if not (TABLES / "comparison.csv").is_file():
        pytest.skip("no run published into docs/results/ yet (python -m havefun.tables table=publish 'inputs=[results]' out_dir=.)")


def test_readme_results_block_is_the_published_tables():
    _published()
    block = generated_block((ROOT / "README.md").read_text())
    assert block is not None, "README.md has no generated results block"
    assert block == readme_block(str(TABLES)), "README.md's results block is stale: re-run table=publish"


def test_docs_results_reading_is_the_published_tables():
    _published()
    block = generated_block((ROOT / "docs" / "RESULTS.md").read_text())
    assert block is not None, "docs/RESULTS.md has no generated block"
    pairs = [r for f in sorted(TABLES.glob("*.pairs.csv")) for r in _read_csv(f)]
    seed_rows = _read_csv(TABLES / "seeds.csv") if (TABLES / "seeds.csv").is_file() else []
    seeds = seed_spread(seed_rows)
    for line in seed_sentences(seeds, seed_rows) + reading(pairs, seeds):
        assert line in block, f"docs/RESULTS.md's reading is stale (re-run table=publish): missing {line!r}"
    for f in sorted(TABLES.glob("*.md")):
        title = f.read_text().splitlines()[0]
        assert title in block, f"docs/RESULTS.md lacks the table {f.name}"
