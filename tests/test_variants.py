"""havefun.variants: the workflow's run table, read by rules/common.smk and havefun.tables."""

import shlex

import numpy as np
import pytest
import yaml

from havefun.tables import ALIASES, INPUT_ROWS, PAPER, REFERENCE, TABLES
from havefun.variants import (
    ABLATIONS,
    MAX_SHOTS,
    PAPER_LAMBDA_SDS,
    Variant,
    check_shots,
    comparison_variant,
    default_lambda_sds,
    parse_variant,
    shell_quote,
)
from tests.conftest import ROOT

# every name the workflow's configs run, with its overrides (as rules/common.smk wrote them before the table)
NAMES = {
    "base": [],
    "sds0.01": ["loss.lambda_sds=0.01"],
    "sds0.05": ["loss.lambda_sds=0.05"],
    "sds1": ["loss.lambda_sds=1.0"],
    "sds0.05_lap0": ["loss.lambda_sds=0.05", "loss.lap=0.0"],
    "sds0.05_lap5": ["loss.lambda_sds=0.05", "loss.lap=5.0"],
    "normal": ["loss.depth=0"],
    "depth": ["loss.normal=0"],
    "none": ["loss.normal=0", "loss.depth=0"],
    "oracle": [],
    "seed1": ["optim.seed=1"],
    "sds0.01_seed2": ["loss.lambda_sds=0.01", "optim.seed=2"],
}


@pytest.mark.parametrize("name", sorted(NAMES))
def test_names_parse_once_and_round_trip(name):
    v = parse_variant(name)
    assert v.name == name and v.overrides == NAMES[name]
    assert v.guided == name.startswith("sds") and v.oracle == (name == "oracle")


@pytest.mark.parametrize("bad", ["sds0", "base_seed1", "seed1_sds0.01", "normal_depth", "lap", "foo", "sdsx", "seed0"])
def test_strict_parse_refuses_unknown_and_non_canonical_names(bad):
    with pytest.raises(ValueError, match="variant"):
        parse_variant(bad)


def test_lenient_parse_reads_the_seed_of_any_tag():
    assert parse_variant("photos", strict=False) == Variant()
    assert parse_variant("sds0.01_seed3", strict=False).seed == 3
    assert parse_variant("mine_seed7_x", strict=False).seed == 7


def test_ablation_rows_run_canonical_variants_and_carry_the_papers_labels():
    for t, a in ABLATIONS.items():
        for r in a.rows:
            assert parse_variant(r.variant.name) == r.variant
        labels = [r.label for r in a.rows]
        assert len(set(labels)) == len(labels) and len({r.variant for r in a.rows}) == len(labels)
        assert set(PAPER.get(t, {})) <= set(labels), t
        assert t in TABLES
    assert ALIASES["ablation_hand"] == {"base": "sds0_lap1", "sds0.01": "sds0.01_lap1", "sds0.05": "sds0.05_lap1", "sds1": "sds1_lap1"}
    assert REFERENCE == {"ablation_sds": "sds0", "ablation_hand": "sds0_lap1", "ablation_normal_depth": "normal_depth", "sds_8shot": "sds0"}
    assert INPUT_ROWS == {"base": "estimated inputs (default)", "oracle": "oracle inputs"}


def test_comparison_variant_is_the_papers_lambda():
    assert [comparison_variant(s, True).name for s in (2, 4, 8)] == ["sds0.05", "sds0.01", "sds0.01"]
    assert comparison_variant(4, False).name == "base" and comparison_variant(4, True).with_seed(1).name == "sds0.01_seed1"
    assert all(default_lambda_sds(s) == lam for s, lam in PAPER_LAMBDA_SDS.items())
    assert default_lambda_sds(np.int64(3)) == 0.05


def test_shell_quote_is_one_word_per_override():
    ovs = ["a=b", "motions=[fist]", "tag='x y'", "name=it's"]
    assert shell_quote(ovs[:2]) == "'a=b' 'motions=[fist]'"
    assert shlex.split(shell_quote(ovs)) == ovs


def test_shots_bound_is_one_constant():
    assert check_shots(1) == 1 and check_shots(np.int64(MAX_SHOTS)) == MAX_SHOTS
    for bad in (0, MAX_SHOTS + 1, True, 2.0, "4"):
        with pytest.raises(ValueError, match=f"shots must be in 1..{MAX_SHOTS}"):
            check_shots(bad)
    # the workflow schema's shot counts (JSON schema: cannot import the constant) say the same
    schema = yaml.safe_load((ROOT / "workflow" / "schemas" / "config.schema.yaml").read_text())
    maxima = []

    def walk(node, key=""):
        if isinstance(node, dict):
            if "shots" in key and node.get("type") in ("integer", "array"):
                maxima.append(node.get("maximum", (node.get("items") or {}).get("maximum")))
            for k, v in node.items():
                walk(v, k)

    walk(schema)
    assert maxima and set(maxima) == {MAX_SHOTS}, maxima


def test_the_tables_are_the_workflow_schemas():
    schema = yaml.safe_load((ROOT / "workflow" / "schemas" / "config.schema.yaml").read_text())
    assert list(schema["properties"]["tables"]["properties"]) == TABLES
