"""A reconstruction run's checkpoint (``checkpoint.pt``) and the resumption rules (docs/RELIABILITY.md).

``checkpoint.pt`` is written every ``optim.checkpoint_every`` steps (atomically, :func:`save_checkpoint`);
a killed run started again with the same ``out_dir`` resumes from it and ends with the same result
as an unbroken run. The checkpoint is bound to what it computes: it stores a hash of the resolved
config (less the keys of :data:`NOT_HASHED`), of the subject's ``subject.json`` and its first
``data.shots`` training frames, and of the prior's checkpoint (:func:`run_fingerprint`); a run whose
hashes differ never resumes from it. ``resume=auto`` then starts over and says which settings changed,
``resume=strict`` refuses, ``resume=never`` always starts over (:func:`load_checkpoint`). Starting
over removes the stale final artifacts of the earlier run first (:func:`remove_stale`).
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from typing import Optional

import torch

from havefun.io import save_torch
from havefun.io.errors import ReconstructionError
from havefun.io.fingerprint import config_items, diff_items, hash_files, hash_items, hash_path

__all__ = ["NOT_HASHED", "RESUME_MODES", "FINAL_ARTIFACTS", "RUN_FILES", "resume_mode", "run_fingerprint", "fingerprint_mismatch",
           "remove_stale", "save_checkpoint", "load_checkpoint", "restore"]

#: config keys that do not change what a run computes: left out of the checkpoint's config hash
#: (``data.subject_dir`` and ``guidance.checkpoint`` are hashed by content instead of by path)
NOT_HASHED = ("out_dir", "tag", "device", "threads", "progress", "resume", "stop_after", "optim.log_every", "optim.render_every",
              "optim.checkpoint_every", "data.subject_dir", "guidance.checkpoint")
#: ``resume=``: auto (resume a matching checkpoint, else start over and say so), strict (resume a
#: matching checkpoint, refuse any other), never (always start over)
RESUME_MODES = ("auto", "strict", "never")
#: the final artifacts of a run (removed before a run that starts over writes new ones)
FINAL_ARTIFACTS = ("avatar.pt", "meta.json", "losses.csv", "renders")
#: names a run folder holds (havefun.io.check_out_dir: a folder of only these is a run folder)
RUN_FILES = ("checkpoint.pt", "config.yaml", *FINAL_ARTIFACTS, "eval", "animate", "reconstruct.log")


def resume_mode(value) -> str:
    """The ``resume=`` mode: auto | strict | never (``true`` / ``false`` mean auto / never)."""
    v = str(value).strip().lower()
    v = {"true": "auto", "false": "never", "yes": "auto", "no": "never"}.get(v, v)
    if v not in RESUME_MODES:
        raise ValueError(f"resume must be one of {', '.join(RESUME_MODES)} (or true/false), got {value!r}")
    return v


def run_fingerprint(cfg) -> dict:
    """What a run computes, as hashes: ``config`` (the resolved config less :data:`NOT_HASHED`),
    ``subject`` (``subject.json`` and the first ``data.shots`` training frames, by content) and
    ``prior`` (the guidance checkpoint, by content; None without one). ``items`` keeps the hashed
    config keys, so that a mismatch can name what changed."""
    items = config_items(cfg, exclude=NOT_HASHED)
    root = Path(cfg.data.subject_dir)
    files = [root / "subject.json"]
    for k in range(int(cfg.data.shots)):
        d = root / "train" / f"{k:04d}"
        files += sorted(q for q in d.iterdir() if q.is_file() and not q.name.startswith("."))
    prior = cfg.guidance.checkpoint if cfg.guidance.backend != "none" else None
    return {"config": hash_items(items), "subject": hash_files(root, files), "prior": hash_path(prior), "items": items}


def fingerprint_mismatch(old: Optional[dict], new: dict) -> Optional[str]:
    """None when ``old`` (a checkpoint's or meta.json's fingerprint) matches ``new``, else what differs."""
    if not old:
        return "it records no settings (written by an older havefun)"
    why = []
    if old.get("config") != new["config"]:
        why.append("settings " + (diff_items(old.get("items") or {}, new["items"]) or "differ"))
    if old.get("subject") != new["subject"]:
        why.append("the subject's data (subject.json or its training frames) differ")
    if old.get("prior") != new["prior"]:
        why.append("the prior checkpoint differs")
    return "; ".join(why) or None


def remove_stale(run_dir: Path, why: str) -> None:
    """Remove an earlier run's checkpoint and final artifacts before starting over."""
    gone = []
    for name in ("checkpoint.pt", *FINAL_ARTIFACTS, "eval", "animate"):
        p = run_dir / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
            gone.append(name + "/")
        elif p.exists() or p.is_symlink():
            p.unlink()
            gone.append(name)
    if gone:
        print(f"[reconstruct] starting over in {run_dir} ({why}): removed the earlier run's {', '.join(gone)}", file=sys.stderr)


def save_checkpoint(path: Path, avatar, opt, sched, step: int, log_rows: list, gen_state, fingerprint: Optional[dict] = None,
                    pose_refine=None, shape_refinement: Optional[dict] = None) -> None:
    """Write ``checkpoint.pt`` atomically: the fingerprint, the next step, the avatar's state, the pose
    corrections, Adam's and the scheduler's states, the logged rows, the generator's state and the
    shape refinement's record (``optim.shape_steps``)."""
    state = {
        "fingerprint": fingerprint,
        "step": step,
        "avatar": avatar.state(),
        "pose_refine": pose_refine.state_dict() if pose_refine is not None else None,
        "optimizer": opt.state_dict(),
        "scheduler": sched.state_dict(),
        "log": log_rows,
        "rng": gen_state,
        "shape_refinement": shape_refinement,
    }
    save_torch(state, path)


def load_checkpoint(run_dir: Path, mode: str, fingerprint: dict, device) -> Optional[dict]:
    """The checkpoint in ``run_dir`` to resume from (``mode``: :func:`resume_mode`), or None to start
    over; starting over removes the earlier run's checkpoint and any final artifacts whose
    fingerprint differs from ``fingerprint`` (:func:`remove_stale`). An unreadable checkpoint, or
    one of other settings with ``resume=strict``, is a :class:`ReconstructionError`."""
    ckpt_path = run_dir / "checkpoint.pt"
    state = None
    if ckpt_path.is_file() and mode != "never":
        try:
            state = torch.load(ckpt_path, map_location=device, weights_only=False)
        except Exception as e:  # noqa: BLE001
            raise ReconstructionError(f"{ckpt_path} exists but cannot be read ({type(e).__name__}: {e}); delete it to start over") from e
        why = fingerprint_mismatch(state.get("fingerprint") if isinstance(state, dict) else None, fingerprint)
        if why is not None:
            if mode == "strict":
                raise ReconstructionError(f"{ckpt_path} was made with other settings ({why}); resume=strict does not start over: "
                                          "pass another out_dir, delete the checkpoint, or resume=auto")
            state = None
            remove_stale(run_dir, why)
    elif mode == "never" and ckpt_path.exists():
        remove_stale(run_dir, "resume=never")
    elif ckpt_path.exists() and not ckpt_path.is_file():
        raise ReconstructionError(f"{ckpt_path} is not a file; remove it")
    if state is None:  # a finished run's artifacts of other settings (or of an unknown run) must not stay
        meta_path = run_dir / "meta.json"
        try:
            old = json.loads(meta_path.read_text()).get("fingerprint") if meta_path.is_file() else None
        except (OSError, ValueError, AttributeError):
            old = None
        if meta_path.exists() or (run_dir / "avatar.pt").exists():
            why = fingerprint_mismatch(old, fingerprint)
            if why is not None:
                remove_stale(run_dir, why)
    return state


def restore(state: dict, run_dir: Path, avatar, opt, sched, gen: torch.Generator, pose_refine=None) -> tuple[list[dict], int]:
    """Load a checkpoint's ``state`` (:func:`load_checkpoint`) into the run's objects; returns the
    logged rows and the step to go on from. A state that does not fit is a :class:`ReconstructionError`."""
    try:
        avatar.load_state_dict({**{k: v for k, v in avatar.state_dict().items() if k.startswith("model.")}, **state["avatar"]["state_dict"]})
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        gen.set_state(state["rng"])
        if pose_refine is not None:
            pose_refine.load_state_dict(state["pose_refine"])
        log_rows = state["log"]
        start = int(state["step"])
    except Exception as e:  # noqa: BLE001
        raise ReconstructionError(f"{run_dir / 'checkpoint.pt'} exists but cannot be resumed ({type(e).__name__}: {e}); delete it to start over") from e
    print(f"[reconstruct] resuming {run_dir} from step {start} (its checkpoint was made with the same settings)", file=sys.stderr)
    return log_rows, start
