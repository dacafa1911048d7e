"""Shared fixtures. Real data lives in ../shared/data (relative to the project root)."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = (ROOT / ".." / "shared" / "data").resolve()
TEST_DATA = ROOT / "tests" / "data"

#: the shared clips with a face (../shared/data/video; no_face.mp4 has none)
FACE_CLIPS = [
    "video/single_face.mp4",
    "video/face_noface.mov",
    "video/variants/single_face_tilt18.mp4",
    "video/variants/single_face_closeup.mp4",
    "video/variants/single_face_dimwarm.mp4",
    "video/speakers/GRID_swiz3n.mp4",
    "video/speakers/VideoReTalking_face5.mp4",
]


def shared_file(rel: str) -> Path:
    """Path of a file in ../shared/data; skips the test (marked as a shared-data skip) if absent.

    .ci/run turns these skips into failures: CI always has the data.
    """
    p = SHARED_DATA / rel
    if not p.exists():
        pytest.skip(f"SHARED-DATA-MISSING: {p} is not there (a fresh clone without ../shared)")
    return p


@pytest.fixture
def shared_data() -> Path:
    if not SHARED_DATA.exists():
        pytest.skip(f"SHARED-DATA-MISSING: {SHARED_DATA} is not there")
    return SHARED_DATA


@pytest.fixture
def makehuman_obj() -> Path:
    return shared_file("meshes/makehuman_head.obj")


# --------------------------------------------------------------------------- CI strictness
_shared_skips: list[str] = []


def pytest_runtest_logreport(report):
    if report.skipped and "SHARED-DATA-MISSING" in str(report.longrepr):
        _shared_skips.append(report.nodeid)


def pytest_sessionfinish(session, exitstatus):
    import os

    if os.environ.get("NURBSFACE_REQUIRE_SHARED") == "1" and _shared_skips:
        session.exitstatus = 1


def pytest_terminal_summary(terminalreporter):
    import os

    if os.environ.get("NURBSFACE_REQUIRE_SHARED") == "1" and _shared_skips:
        terminalreporter.write_line(
            f"FAILED: {len(_shared_skips)} tests skipped because ../shared/data is missing "
            "(NURBSFACE_REQUIRE_SHARED=1):",
            red=True,
        )
        for n in _shared_skips[:20]:
            terminalreporter.write_line(f"  {n}")
