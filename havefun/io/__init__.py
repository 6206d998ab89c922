"""Artifact I/O: atomic writes, output-folder checks, one-line errors, clean termination by a
scheduler. See docs/RELIABILITY.md."""

from havefun.io.atomic import atomic_dir, atomic_path, ensure_dir, remove_stale_temporaries, save_torch, write_json_atomic
from havefun.io.errors import OutputError, describe, one_line_errors, require_arguments
from havefun.io.outdir import OutDirError, check_out_dir
from havefun.io.signals import exit_on_sigterm

__all__ = ["atomic_path", "atomic_dir", "write_json_atomic", "save_torch", "ensure_dir", "remove_stale_temporaries",
           "OutputError", "describe", "one_line_errors", "require_arguments", "OutDirError", "check_out_dir", "exit_on_sigterm"]
