"""havefun.io.fingerprint: file digests independent of how the folder is named (relative or absolute)."""

import os

from havefun.io.fingerprint import hash_files


def test_hash_files_relative_and_absolute_roots_agree(tmp_path, monkeypatch):
    root = tmp_path / "results" / "subject"
    (root / "train").mkdir(parents=True)
    (root / "subject.json").write_text("{}")
    (root / "train" / "a.png").write_bytes(b"abc")
    absolute = hash_files(root, [root / "subject.json", root / "train" / "a.png"])
    monkeypatch.chdir(tmp_path)
    rel = os.path.join("results", "subject")
    from pathlib import Path

    assert hash_files(rel, [Path(rel) / "subject.json", Path(rel) / "train" / "a.png"]) == absolute
    assert hash_files(root, ["subject.json", "train/a.png"]) == absolute  # names relative to the root
    (root / "train" / "a.png").write_bytes(b"abd")
    assert hash_files(rel, [Path(rel) / "subject.json", Path(rel) / "train" / "a.png"]) != absolute
