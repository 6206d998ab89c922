"""The fast MakeHuman target reader gives Anny's own result, value for value."""

import gzip
import random
from pathlib import Path

import pytest
import torch

from havefun.body._anny_fast import fast_target_reader, load_blend_shape_fast, load_blend_shape_ref

anny = pytest.importorskip("anny")
TARGETS = sorted((Path(anny.__file__).parent / "data" / "mpfb2" / "targets").rglob("*.target.gz"))


class _Scale:  # stands in for Anny's world transformation (a roma rigid/linear transform)
    def apply(self, x):
        return x * 0.1


@pytest.mark.skipif(not TARGETS, reason="Anny's target files are not installed")
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_matches_anny_on_real_targets(dtype):
    files = random.Random(0).sample(TARGETS, min(8, len(TARGETS)))
    for f in files:
        ref = load_blend_shape_ref(f, 20000, _Scale(), dtype)
        got = load_blend_shape_fast(f, 20000, _Scale(), dtype)
        assert got.dtype == ref.dtype
        assert torch.equal(got, ref), f


def _write(tmp_path, text):
    p = tmp_path / "t.target.gz"
    with gzip.open(p, "wt") as f:
        f.write(text)
    return p


def test_repeated_id_keeps_last_line_like_anny(tmp_path):
    p = _write(tmp_path, "2 0 .5 -.25\n0 1 2 3\n2 .125 0 0\n")
    ref = load_blend_shape_ref(p, 4, _Scale(), torch.float64)
    got = load_blend_shape_fast(p, 4, _Scale(), torch.float64)
    assert torch.equal(got, ref)
    assert got[2].tolist() == pytest.approx([0.0125, 0.0, 0.0])


def test_empty_file(tmp_path):
    p = _write(tmp_path, "")
    assert torch.equal(load_blend_shape_fast(p, 3, _Scale(), torch.float32), torch.zeros(3, 3))


def test_bad_files_name_the_file(tmp_path):
    with pytest.raises(ValueError, match=r"t\.target\.gz: vertex id out of range"):
        load_blend_shape_fast(_write(tmp_path, "5 0 0 0\n"), 4, _Scale(), torch.float32)
    with pytest.raises(ValueError, match=r"t\.target\.gz: expected 4 numbers a line"):
        load_blend_shape_fast(_write(tmp_path, "1 0 0\n"), 4, _Scale(), torch.float32)


def test_context_manager_restores_anny():
    from anny.models import full_model

    original = full_model.load_blend_shape
    with fast_target_reader():
        assert full_model.load_blend_shape is load_blend_shape_fast
        with fast_target_reader():
            assert full_model.load_blend_shape is load_blend_shape_fast
        assert full_model.load_blend_shape is load_blend_shape_fast
    assert full_model.load_blend_shape is original
