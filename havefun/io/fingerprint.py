"""Fingerprints that bind a checkpoint to what it computes: hashes of a resolved config and of the
input files it reads.

:func:`config_items` flattens a config to ``{"loss.mask": 2.0, ...}`` less the keys that do not
change the result (device, logging, progress, the output folder, labels); :func:`hash_items` and
:func:`hash_files` make SHA-256 digests of them. A resumed run compares the digests stored in its
checkpoint with its own and, on a mismatch, names the keys that differ (:func:`diff_items`).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Iterable, Mapping, Optional, Sequence

__all__ = ["config_items", "hash_items", "hash_files", "hash_path", "diff_items"]


def _flatten(obj: Any, prefix: str, out: dict) -> None:
    if isinstance(obj, Mapping):
        if not obj and prefix:
            out[prefix] = {}
        for k, v in obj.items():
            _flatten(v, f"{prefix}.{k}" if prefix else str(k), out)
    else:
        out[prefix] = list(obj) if isinstance(obj, (list, tuple)) else obj


def config_items(cfg: Any, exclude: Sequence[str] = ()) -> dict:
    """``{dotted.key: value}`` of a (dataclass / DictConfig / dict) config, resolved, less ``exclude``
    (exact keys, or prefixes ending in ``.``)."""
    from dataclasses import is_dataclass

    from omegaconf import DictConfig, OmegaConf

    if is_dataclass(cfg) or isinstance(cfg, DictConfig):
        cfg = OmegaConf.to_container(OmegaConf.structured(cfg) if is_dataclass(cfg) else cfg, resolve=True)
    flat: dict = {}
    _flatten(cfg, "", flat)
    return {k: v for k, v in sorted(flat.items()) if not any(k == e or (e.endswith(".") and k.startswith(e)) for e in exclude)}


def hash_items(items: Mapping) -> str:
    """SHA-256 of a JSON-able mapping (key order does not matter)."""
    return hashlib.sha256(json.dumps(items, sort_keys=True, default=str).encode()).hexdigest()


def hash_files(root, files: Iterable) -> str:
    """SHA-256 over the relative names and contents of ``files`` (paths under ``root``), in sorted order."""
    root = Path(root)
    h = hashlib.sha256()
    for f in sorted(Path(f) for f in files):
        # a path under root (absolute, or relative like root itself) is named relative to root, so the
        # digest does not depend on where the folder lies; any other path is taken relative to root
        if f.is_relative_to(root):
            rel, path = f.relative_to(root).as_posix(), f
        else:
            rel, path = f.as_posix(), (f if f.is_absolute() else root / f)
        h.update(rel.encode() + b"\0")
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
        h.update(b"\0")
    return h.hexdigest()


def hash_path(path, max_bytes: int = 256 << 20) -> Optional[str]:
    """A fingerprint of a file or folder: the SHA-256 of its contents (files up to ``max_bytes``
    together), else of the names, sizes and modification times; None when it does not exist."""
    if path is None:
        return None
    p = Path(path)
    if not p.exists():
        return None
    files = [p] if p.is_file() else sorted(q for q in p.rglob("*") if q.is_file())
    if sum(f.stat().st_size for f in files) <= max_bytes:
        return hash_files(p if p.is_dir() else p.parent, files)
    h = hashlib.sha256()
    for f in files:
        st = f.stat()
        h.update(f"{f.relative_to(p) if p.is_dir() else f.name}\0{st.st_size}\0{st.st_mtime_ns}\0".encode())
    return "stat:" + h.hexdigest()


def diff_items(old: Mapping, new: Mapping, limit: int = 6) -> str:
    """``"loss.mask 2.0 -> 0.0, data.shots 2 -> 1"``: the keys whose values differ."""
    keys = [k for k in sorted(set(old) | set(new)) if old.get(k, "<unset>") != new.get(k, "<unset>")]
    parts = [f"{k} {old.get(k, '<unset>')!r} -> {new.get(k, '<unset>')!r}" for k in keys[:limit]]
    if len(keys) > limit:
        parts.append(f"and {len(keys) - limit} more")
    return ", ".join(parts)

