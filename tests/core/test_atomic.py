"""Atomic writes: all or nothing, the old file kept on failure, normal permissions."""

import os

import pytest

from nurbsface.core.atomic import atomic_path, atomic_write_json, atomic_write_text
from nurbsface.core.errors import OutputExistsError


def test_failure_keeps_old_file_and_leaves_no_temp(tmp_path):
    p = tmp_path / "a.json"
    atomic_write_text(p, "old")
    with pytest.raises(RuntimeError), atomic_path(p) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash mid-write")
    assert p.read_text() == "old"
    assert [x.name for x in tmp_path.iterdir()] == ["a.json"]


def test_refuses_overwrite_without_force(tmp_path):
    p = tmp_path / "a.txt"
    atomic_write_text(p, "x")
    with pytest.raises(OutputExistsError, match="--force"):
        atomic_write_text(p, "y", force=False)
    assert p.read_text() == "x"


def test_mode_is_like_a_plain_file(tmp_path):
    p = tmp_path / "n.json"
    atomic_write_json(p, {"a": 1})
    mask = os.umask(0)
    os.umask(mask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~mask
    os.chmod(p, 0o640)
    atomic_write_json(p, {"a": 2})
    assert p.stat().st_mode & 0o777 == 0o640


def test_nan_is_refused(tmp_path):
    with pytest.raises(ValueError):
        atomic_write_json(tmp_path / "x.json", {"a": float("nan")})
    assert not (tmp_path / "x.json").exists()


def test_file_errors_stay_one_line():
    """A field name taken from a damaged file cannot break the one-line error (found by the
    project fuzzer: a key holding a newline)."""
    from nurbsface.core.errors import FileFormatError

    e = FileFormatError("p.json", "unknown field\nreally", "gains.\n\x07x")
    assert "\n" not in str(e) and "\x07" not in str(e)
    assert str(e) == "p.json: gains.\\n\\x07x: unknown field\\nreally"


# --------------------------------------------------------------------------- output plans
def _names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_plan_commits_all_or_nothing(tmp_path):
    """Issue 13 item 4: a failure after one output was written leaves every old output."""
    from nurbsface.core.atomic import OutputPlan

    a, b = tmp_path / "t.json", tmp_path / "t.csv"
    a.write_text("old track")
    b.write_text("old csv")
    with pytest.raises(RuntimeError), OutputPlan(force=True) as plan:
        plan.file(a)
        plan.file(b)
        plan.temp(a).write_text("new track")
        raise RuntimeError("the overlay failed")
    assert a.read_text() == "old track" and b.read_text() == "old csv"
    assert _names(tmp_path) == ["t.csv", "t.json"]
    with OutputPlan(force=True) as plan:
        plan.file(a)
        plan.file(b)
        plan.temp(a).write_text("new track")
        plan.temp(b).write_text("new csv")
        assert a.read_text() == "old track"  # nothing moves before the end
    assert a.read_text() == "new track" and b.read_text() == "new csv"
    assert _names(tmp_path) == ["t.csv", "t.json"]


def test_plan_refuses_before_any_work(tmp_path):
    from nurbsface.core.atomic import OutputPlan
    from nurbsface.core.errors import NurbsfaceError

    (tmp_path / "in.mp4").write_bytes(b"video")
    (tmp_path / "f").write_text("a file")
    (tmp_path / "d").mkdir()
    cases = [
        (dict(inputs=[tmp_path / "in.mp4"], force=True), tmp_path / "in.mp4", "is an input"),
        (
            dict(inputs=[tmp_path / "d" / ".." / "in.mp4"], force=True),
            tmp_path / "in.mp4",
            "is an input",
        ),
        (dict(), tmp_path / "f", "already exists"),
        (dict(force=True), tmp_path / "d", "is a folder"),
        (dict(), tmp_path / "nodir" / "x.png", "does not exist"),
        (dict(), tmp_path / "f" / "x.png", "is not a folder"),
    ]
    for kw, out, problem in cases:
        with pytest.raises(NurbsfaceError, match=problem), OutputPlan(**kw) as plan:
            plan.file(out)
    with pytest.raises(NurbsfaceError, match="two outputs"), OutputPlan() as plan:
        plan.file(tmp_path / "o.csv")
        plan.file(tmp_path / "." / "o.csv")
    assert _names(tmp_path) == ["d", "f", "in.mp4"]  # no temporary left by any refusal
    assert (tmp_path / "f").read_text() == "a file"


def test_plan_folder_only_adds_and_refuses_clashes(tmp_path):
    """Issue 13 item 1: an output folder receives the files written, nothing is deleted."""
    from nurbsface.core.atomic import OutputPlan
    from nurbsface.core.errors import NurbsfaceError, OutputExistsError

    d = tmp_path / "proj"
    d.mkdir()
    (d / "project.json").write_text("{}")
    (d / "frame_00000.obj").write_text("old")
    with pytest.raises(OutputExistsError, match="frame_00000.obj"), OutputPlan() as plan:
        plan.folder(d, "frame_*.obj")
    with (
        pytest.raises(NurbsfaceError, match="would be overwritten"),
        OutputPlan(force=True, inputs=[d / "frame_00000.obj"]) as plan,
    ):
        plan.folder(d, "frame_*.obj")
    with OutputPlan(force=True, inputs=[d / "project.json"]) as plan:
        plan.folder(d, "frame_*.obj")
        for i in range(2):
            (plan.temp(d) / f"frame_{i:05d}.obj").write_text(f"new {i}")
    assert _names(d) == ["frame_00000.obj", "frame_00001.obj", "project.json"]
    assert (d / "frame_00000.obj").read_text() == "new 0" and (
        d / "project.json"
    ).read_text() == "{}"
    assert _names(tmp_path) == ["proj"]


def test_messages_name_the_real_output(tmp_path):
    from nurbsface.core.atomic import OutputPlan, is_temp_path, scrub_temp_names
    from nurbsface.core.errors import NurbsfaceError

    out = tmp_path / "x.glb"
    with pytest.raises(OSError) as ei, OutputPlan() as plan:
        plan.file(out)
        tmp = plan.temp(out)
        assert is_temp_path(tmp) and tmp.parent == tmp_path and tmp.suffix == ".glb"
        raise OSError(28, "No space left on device", str(tmp))
    assert ei.value.filename == str(out)
    with pytest.raises(NurbsfaceError) as ei, OutputPlan() as plan:
        plan.file(out)
        raise NurbsfaceError(f"{plan.temp(out)}: could not encode the image")
    assert str(ei.value) == f"{out}: could not encode the image"
    assert (
        scrub_temp_names("/a/.x.glb.nf123-ab_c9.tmp.glb: Read-only file system")
        == "/a/x.glb: Read-only file system"
    )


def test_stale_temporaries_of_dead_processes_are_removed(tmp_path):
    import subprocess
    import sys

    from nurbsface.core.atomic import OutputPlan

    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True
    ).stdout.strip()
    stale = tmp_path / f".x.csv.nf{dead}-abc123.tmp.csv"
    stale.write_text("half")
    mine = tmp_path / f".x.csv.nf{os.getpid()}-zzz.tmp.csv"  # a live process: left alone
    mine.write_text("busy")
    other = tmp_path / ".notes.txt.nf1x.tmp"  # not our pattern: never touched
    other.write_text("user")
    with OutputPlan() as plan:
        plan.file(tmp_path / "x.csv")
        plan.temp(tmp_path / "x.csv").write_text("new")
    assert not stale.exists() and mine.exists() and other.exists()
    assert (tmp_path / "x.csv").read_text() == "new"


def test_plan_checks_space_and_writability_up_front(tmp_path, monkeypatch):
    """A full disk or a read-only folder is found when the output is declared, before the work,
    and the message names the output (not a temporary)."""
    import collections
    import errno

    from nurbsface.core import atomic
    from nurbsface.core.atomic import OutputPlan
    from nurbsface.core.errors import NurbsfaceError

    out = tmp_path / "x.glb"
    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(atomic.shutil, "disk_usage", lambda p: usage(10**9, 10**9 - 1000, 1000))
    with (
        pytest.raises(NurbsfaceError, match=r"x\.glb: not enough free space"),
        OutputPlan() as plan,
    ):
        plan.file(out)
    monkeypatch.undo()

    def read_only(*a, **k):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(atomic.tempfile, "mkstemp", read_only)
    with pytest.raises(NurbsfaceError) as ei, OutputPlan() as plan:
        plan.file(out)
    assert str(ei.value) == f"{out}: cannot write in {tmp_path}: Read-only file system"
    assert list(tmp_path.iterdir()) == []
