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
