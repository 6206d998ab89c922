"""The Anny asset build runs once per machine, never twice at the same time, and shows progress:
processes racing for assets on a tiny fake build (no real Anny: a real build takes minutes)."""

import io
import json
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

from havefun.body._build import Progress, exclusive

ROOT = Path(__file__).resolve().parents[2]

_FAKE = textwrap.dedent('''
    import json, sys, time
    import torch
    import havefun.body.anny_model as am

    cache, kind, log = sys.argv[1], sys.argv[2], sys.argv[3]

    def fake_build_anny(kind, skinning_method="lbs"):
        with open(log, "a") as f:
            f.write(json.dumps({"kind": kind, "start": time.time()}) + "\\n")
        time.sleep(1.5)
        with open(log, "a") as f:
            f.write(json.dumps({"kind": kind, "end": time.time()}) + "\\n")
        return "fake"

    def fake_build_asset(kind, anny_model=None):
        assert anny_model == "fake"
        a = {k: torch.zeros(1) for k in am._REQUIRED}
        a.update(format=am.FORMAT_NAME, format_version=am.FORMAT_VERSION, kind=kind, anny_version=am._installed_anny_version())
        return a

    am.build_anny, am.build_asset = fake_build_anny, fake_build_asset
    print(json.dumps({"kind": am.ensure_asset(kind, cache)["kind"]}))
''')


def _race(tmp_path, kinds):
    script = tmp_path / "fake_build.py"
    script.write_text(_FAKE)
    cache, log = tmp_path / "cache", tmp_path / "builds.jsonl"
    env = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "1", "ANNY_CACHE_DIR": str(tmp_path / "anny")}
    procs = [subprocess.Popen([sys.executable, str(script), str(cache), k, str(log)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path) for k in kinds]
    outs = [p.communicate(timeout=180) for p in procs]
    for p, (o, e) in zip(procs, outs):
        assert p.returncode == 0, e
    events = [json.loads(line) for line in log.read_text().splitlines()]
    return cache, outs, events


def test_racing_processes_build_each_asset_once_and_one_at_a_time(tmp_path):
    """Three processes start at once, two of them needing the hand: the hand is built once, the
    body once, never both at the same time; the waiters say whom they wait for; the builder shows
    numbered steps with an estimate. A fourth, after the hand asset went missing, estimates from
    this machine's recorded build time."""
    cache, outs, events = _race(tmp_path, ["hand", "body", "hand"])
    assert [json.loads(o)["kind"] for o, _ in outs] == ["hand", "body", "hand"]  # every process gets its asset
    starts = [e for e in events if "start" in e]
    assert sorted(e["kind"] for e in starts) == ["body", "hand"]  # each built once
    spans = {}
    for e in events:
        spans.setdefault(e["kind"], {}).update(e)
    a, b = sorted(spans.values(), key=lambda s: s["start"])
    assert a["end"] <= b["start"]  # one Anny build at a time, whatever the kind
    errs = [e for _, e in outs]
    hand_builder = [e for e in (errs[0], errs[2]) if "[1/3]" in e]
    assert len(hand_builder) == 1
    hand_waiter = errs[2] if hand_builder[0] is errs[0] else errs[0]
    assert "waiting for building the Anny " in hand_waiter and "(pid " in hand_waiter
    assert "building the Anny hand asset (~60 s, a first build on a 2-core machine)" in hand_builder[0]
    assert "[3/3] writing" in hand_builder[0] and "done in" in hand_builder[0]
    rec = json.loads((cache / "anny_build_times.json").read_text())
    assert set(rec) == {"body", "hand"} and 1.4 < rec["hand"]["seconds"] < 120
    assert (cache / "anny_hand_v1.pt").is_file() and (tmp_path / "anny" / "havefun_build.lock").is_file()
    assert not (tmp_path / "anny" / "havefun_build.lock.owner").exists()

    (cache / "anny_hand_v1.pt").unlink()
    _, outs, events2 = _race(tmp_path, ["hand"])
    assert len(events2) == len(events) + 2  # rebuilt once
    assert f"(~{rec['hand']['seconds']:.0f} s, the last build on this machine)" in outs[0][1]


def test_progress_reports_elapsed_and_time_left():
    buf = io.StringIO()
    with Progress("building the thing", 10.0, 2, every=0.05, basis="a guess", stream=buf) as p:
        with p.step("first"):
            time.sleep(0.2)
        with p.step("second"):
            pass
    lines = buf.getvalue().splitlines()
    assert lines[0] == "havefun.body: building the thing (~10 s, a guess) …"
    assert lines[1] == "havefun.body: [1/2] first: 0 s, ~10 s left"
    beats = [ln for ln in lines if ln.endswith("s left ([1/2] first)")]
    assert len(beats) >= 2 and all(ln.startswith("havefun.body: building the thing … ") for ln in beats)
    assert any(ln.startswith("havefun.body: [2/2] second") for ln in lines)
    assert lines[-1].startswith("havefun.body: building the thing: done in 0.")

    buf = io.StringIO()
    with Progress("late", 0.01, 1, every=0.05, stream=buf) as p:
        with p.step("slow"):
            time.sleep(0.12)
    assert "past the ~0 s estimate" in buf.getvalue()


def test_a_waiter_says_whom_it_waits_for(tmp_path):
    lock = tmp_path / "x.lock"
    inside, release = threading.Event(), threading.Event()

    def hold():
        with exclusive(lock, "holding it"):
            inside.set()
            release.wait(30)

    t = threading.Thread(target=hold)
    t.start()
    assert inside.wait(30)
    threading.Timer(0.5, release.set).start()
    buf = io.StringIO()
    with exclusive(lock, "me", report_every=0.2, stream=buf) as waited:
        assert waited > 0.3 and release.is_set()  # it got the lock only after the holder let go
    t.join(30)
    msgs = buf.getvalue().splitlines()
    assert len(msgs) >= 2 and "waiting for holding it (pid " in msgs[0] and str(lock) in msgs[0]
