"""Artifact I/O: atomic writes, checkpoints, clean termination by a scheduler."""

from havefun.io.atomic import atomic_path, atomic_dir, write_json_atomic
from havefun.io.signals import exit_on_sigterm

__all__ = ["atomic_path", "atomic_dir", "write_json_atomic", "exit_on_sigterm"]
