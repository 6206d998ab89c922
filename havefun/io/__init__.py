"""Artifact I/O: atomic writes, checkpoints."""

from havefun.io.atomic import atomic_path, atomic_dir, write_json_atomic

__all__ = ["atomic_path", "atomic_dir", "write_json_atomic"]
