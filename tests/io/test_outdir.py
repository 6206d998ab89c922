"""havefun.io: the output-folder check, failed writes as one line naming the path and the cause, and
the removal of stale temporaries (issue 16)."""

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from havefun.io import (OutDirError, OutputError, atomic_dir, atomic_path, check_out_dir, describe, ensure_dir,
                        remove_stale_temporaries, require_arguments, save_torch, write_json_atomic)


def test_out_dir_that_is_contains_or_lies_inside_an_input_is_refused(tmp_path):
    album = tmp_path / "album"
    album.mkdir()
    (album / "a.jpg").write_bytes(b"x")
    for out, what in ((album, "is the input photos="), (tmp_path, "contains the input photos="), (album / "pre", "lies inside the input photos=")):
        with pytest.raises(OutDirError, match=what):
            check_out_dir(out, app="preprocess", markers=("preprocess.json",), inputs={"photos": album})
    # parents_ok: inside is fine (evaluate's RUN/eval), being or containing it is not
    check_out_dir(album / "eval", app="evaluate", markers=("metrics.json",), parents_ok={"run_dir": album})
    with pytest.raises(OutDirError, match="is the input run_dir="):
        check_out_dir(album, app="evaluate", markers=("metrics.json",), parents_ok={"run_dir": album})
    assert (album / "a.jpg").read_bytes() == b"x"


def test_only_own_or_empty_folders_are_replaced(tmp_path):
    (tmp_path / "new").mkdir()
    check_out_dir(tmp_path / "new", app="generate", markers=("subject.json",))  # empty
    check_out_dir(tmp_path / "absent", app="generate", markers=("subject.json",))  # new
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("years of work")
    with pytest.raises(OutDirError, match=r"^out_dir=.*foreign holds files generate did not write \(thesis.tex; no subject.json\)"):
        check_out_dir(foreign, app="generate", markers=("subject.json",))
    (foreign / "subject.json").write_text("{}")
    check_out_dir(foreign, app="generate", markers=("subject.json",))  # carries the marker: ours
    run = tmp_path / "run"
    (run / "hydra").mkdir(parents=True)
    (run / "reconstruct.log").write_text("")
    (run / "config.yaml").write_text("")
    check_out_dir(run, app="reconstruct", markers=("meta.json", "checkpoint.pt"), own=("config.yaml",))  # only names it writes


def test_file_in_the_way_is_one_line(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputError, match=r"^cannot write .*file/sub: .*file is a file, not a folder$"):
        check_out_dir(f / "sub", app="x", markers=("m",))
    with pytest.raises(OutputError, match=r"^cannot write .*file: it is a file, not a folder$"):
        check_out_dir(f, app="x", markers=("m",))
    with pytest.raises(OutputError, match=r"^cannot write .*file/sub: .*file is a file, not a folder$"):
        ensure_dir(f / "sub")
    with pytest.raises(OutputError, match=r"^cannot write .*file/m.json: .*file is a file, not a folder$"):
        write_json_atomic(f / "m.json", {})
    assert describe(OutputError(f, "No space left on device")) == f"cannot write {f}: No space left on device"


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EEXIST])
def test_failed_writes_name_the_path_and_the_cause(tmp_path, monkeypatch, code):
    import torch

    dst = tmp_path / "avatar.pt"
    dst.write_bytes(b"the good one")

    def failing_save(obj, f, *a, **k):
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(torch, "save", failing_save)
    with pytest.raises(OutputError) as e:
        save_torch({"a": 1}, dst)
    assert str(e.value) == f"cannot write {dst}: {os.strerror(code)}" and e.value.errno == code
    assert dst.read_bytes() == b"the good one"  # untouched
    assert [p.name for p in tmp_path.iterdir()] == ["avatar.pt"]  # no temporary left


def test_torch_short_write_is_explained_by_the_file_system(tmp_path, monkeypatch):
    """torch.save to a path reports a full disk as "enforce fail at inline_container.cc ... unexpected
    pos": the writer names the path and, from the file system's state, the cause."""
    import havefun.io.errors as E

    monkeypatch.setattr(E, "_filesystem_state", lambda p: (errno.ENOSPC, os.strerror(errno.ENOSPC)))
    with pytest.raises(OutputError, match=r"cannot write .*ckpt.pt: No space left on device$"):
        with atomic_path(tmp_path / "ckpt.pt"):
            raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 704 vs 598")
    monkeypatch.setattr(E, "_filesystem_state", lambda p: None)
    with pytest.raises(OutputError, match=r"cannot write .*ckpt.pt: the write failed \(RuntimeError: \[enforce fail"):
        with atomic_path(tmp_path / "ckpt.pt"):
            raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 704 vs 598")


def test_real_full_device_through_save_torch(tmp_path, monkeypatch):
    """/dev/full: a real ENOSPC from the kernel, through the unbuffered writer of save_torch."""
    import torch

    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    real_open = open

    def to_full(path, mode="r", *a, **k):
        return real_open("/dev/full", mode, *a, **k) if str(path).endswith(".tmp.pt") else real_open(path, mode, *a, **k)

    monkeypatch.setattr("builtins.open", to_full)
    with pytest.raises(OutputError, match=r"cannot write .*big.pt: No space left on device"):
        save_torch({"x": torch.zeros(100_000)}, tmp_path / "big.pt")


def test_errors_inside_the_block_that_are_not_writes_pass_through(tmp_path):
    with pytest.raises(FileNotFoundError):
        with atomic_path(tmp_path / "out.json"):
            open(tmp_path / "missing-input.json")
    with pytest.raises(RuntimeError, match="a bug"):
        with atomic_dir(tmp_path / "d"):
            raise RuntimeError("a bug")
    with pytest.raises(OutputError, match=r"cannot write .*d/images/x.png: No space left on device"):
        with atomic_dir(tmp_path / "d") as tmp:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp / "images" / "x.png"))
    assert not (tmp_path / "d").exists() and list(tmp_path.iterdir()) == []


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_stale_temporaries_of_dead_writers_are_removed(tmp_path):
    dead = _dead_pid()
    live = os.getpid()
    names = [f".walk.{dead}.tmp.mp4", f".avatar.{dead}.tmp.pt", f".subject.{dead}.tmp", f".subject.{dead}.old", f".live.{live}.tmp.pt",
             "keep.mp4", ".hidden"]
    for n in names:
        (tmp_path / n).mkdir() if n.endswith((".tmp", ".old")) else (tmp_path / n).write_text("x")
    gone = remove_stale_temporaries(tmp_path, name="subject")
    assert sorted(p.name for p in gone) == [f".subject.{dead}.old", f".subject.{dead}.tmp"]
    gone = remove_stale_temporaries(tmp_path)
    assert sorted(p.name for p in gone) == [f".avatar.{dead}.tmp.pt", f".walk.{dead}.tmp.mp4"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([f".live.{live}.tmp.pt", "keep.mp4", ".hidden"])


def test_check_out_dir_removes_stale_temporaries_when_a_job_starts(tmp_path):
    dead = _dead_pid()
    out = tmp_path / "animate"
    out.mkdir()
    (out / "animate.json").write_text("{}")
    (out / f".walk.{dead}.tmp.mp4").write_text("half")  # a killed animation's video
    (tmp_path / f".animate.{dead}.tmp").mkdir()  # a killed atomic_dir of this folder
    check_out_dir(out, app="animate", markers=("animate.json",))
    assert sorted(p.name for p in out.iterdir()) == ["animate.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["animate"]


def test_require_arguments(capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        require_arguments("reconstruct", ["out_dir", "data.subject_dir"], argv=["data.subject_dir=S"], example="out_dir=RUN")
    assert e.value.code == 1
    assert capsys.readouterr().err == "reconstruct: error: out_dir is required: pass out_dir=... (e.g. out_dir=RUN)\n"
    assert require_arguments("x", ["out_dir"], argv=["--help"]) == {}
    f = tmp_path / "f"
    f.write_text("")
    with pytest.raises(SystemExit):
        require_arguments("reconstruct", ["out_dir"], argv=[f"out_dir={f}/run"], run_dir="out_dir")
    assert capsys.readouterr().err == f"reconstruct: error: cannot write {f}/run: {f} is a file, not a folder\n"


@pytest.mark.parametrize("code", [errno.EROFS, errno.EACCES])
def test_ensure_dir_writable_checks_a_file_can_be_written(tmp_path, monkeypatch, capsys, code):
    """A read-only disk or a folder without write permission that already exists: one line when the job
    starts (and before Hydra writes its run folder's log and hydra/*.yaml), not after its work."""
    import havefun.io.atomic as A

    out = tmp_path / "run"
    out.mkdir()
    ensure_dir(out, writable=True)
    assert list(out.iterdir()) == []  # the check leaves nothing behind
    real = os.open

    def refuse(p, flags, *a, **k):
        if flags & os.O_CREAT and Path(p).parent == out:
            raise OSError(code, os.strerror(code), os.fsdecode(p))
        return real(p, flags, *a, **k)

    monkeypatch.setattr(A.os, "open", refuse)
    ensure_dir(out)  # no check asked: passes
    with pytest.raises(OutputError, match=rf"^cannot write {out}: {os.strerror(code)}$"):
        ensure_dir(out, writable=True)
    with pytest.raises(SystemExit):
        require_arguments("reconstruct", ["out_dir"], argv=[f"out_dir={out}"], run_dir="out_dir")
    assert capsys.readouterr().err == f"reconstruct: error: cannot write {out}: {os.strerror(code)}\n"


def test_real_chmod_read_only_folder(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root writes into a mode-0555 folder")
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o555)
    try:
        with pytest.raises(OutputError, match=rf"^cannot write {out}: Permission denied$"):
            ensure_dir(out, writable=True)
        with pytest.raises(OutputError, match=rf"^cannot write {out / 'a.json'}: Permission denied$"):
            write_json_atomic(out / "a.json", {})
    finally:
        out.chmod(0o755)


def test_video_writer_checks_what_ffmpeg_wrote(tmp_path, monkeypatch):
    """imageio-ffmpeg ignores ffmpeg's exit status: on a full disk (here /dev/full, a real ENOSPC to
    ffmpeg) write_video returned as if all went well and left an empty video. Now the frames are
    counted: the earlier video stays and the error names the path and the cause."""
    import numpy as np

    import havefun.io.errors as E
    from havefun.motion.video import write_video

    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full")
    frames = np.zeros((5, 32, 32, 3), np.uint8)
    dst = write_video(frames, tmp_path / "walk.mp4", 10)
    good = dst.read_bytes()
    (tmp_path / f".walk.{os.getpid()}.tmp.mp4").symlink_to("/dev/full")
    with pytest.raises(OutputError, match=r"^cannot write .*walk.mp4: ffmpeg wrote 0 of 5 frames"):
        write_video(frames, dst, 10)
    assert dst.read_bytes() == good and [p.name for p in tmp_path.iterdir()] == ["walk.mp4"]
    (tmp_path / f".walk.{os.getpid()}.tmp.mp4").symlink_to("/dev/full")
    monkeypatch.setattr(E, "_filesystem_state", lambda p: (errno.ENOSPC, os.strerror(errno.ENOSPC)))  # as a full disk shows
    with pytest.raises(OutputError, match=r"^cannot write .*walk.mp4: No space left on device$"):
        write_video(frames, dst, 10)
    assert dst.read_bytes() == good


def test_atomic_dir_names_a_nested_failed_write_where_it_was_meant_to_go(tmp_path):
    """A failed write inside an atomic folder names DST/metrics.json, not the hidden temporary folder;
    the earlier folder stays whole."""
    dst = tmp_path / "eval"
    dst.mkdir()
    (dst / "metrics.json").write_text("earlier")
    (dst / "eval_grid.png").write_bytes(b"earlier")
    with pytest.raises(OutputError) as e:
        with atomic_dir(dst) as tmp:
            (tmp / "eval_grid.png").write_bytes(b"new")
            with atomic_path(tmp / "metrics.json"):
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert str(e.value) == f"cannot write {dst / 'metrics.json'}: No space left on device"
    assert (dst / "metrics.json").read_text() == "earlier" and (dst / "eval_grid.png").read_bytes() == b"earlier"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eval"]
