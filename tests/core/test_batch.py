"""`nurbsface batch` on a real Dask LocalCluster (2 worker processes): failure rows, exit codes,
kill and resume, and outputs identical to the single-video commands.

The clips are the shared videos cut to a few frames with PyAV (tmp folders), so the whole file
stays within about a minute on the shared 2-core machine.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

from nurbsface.app.cli import main as cli_main
from nurbsface.core import batch as B
from nurbsface.core.errors import NurbsfaceError
from tests.conftest import ROOT, shared_file

pytestmark = pytest.mark.shared_data


def cut(src: Path, dst: Path, n: int) -> Path:
    """The first ``n`` frames of ``src`` as H.264 MP4 at ``dst`` (PyAV, same size and rate)."""
    import av

    dst.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(src)) as inp, av.open(str(dst), "w") as out:
        vs = inp.streams.video[0]
        rate = Fraction(vs.average_rate or 25).limit_denominator(1001)
        ost = out.add_stream("libx264", rate=rate)
        ost.width, ost.height, ost.pix_fmt = (
            vs.codec_context.width,
            vs.codec_context.height,
            "yuv420p",
        )
        ost.options = {"crf": "12"}
        for i, fr in enumerate(inp.decode(vs)):
            if i >= n:
                break
            vf = av.VideoFrame.from_ndarray(fr.to_ndarray(format="bgr24"), format="bgr24")
            vf.pts, vf.time_base = i, 1 / rate
            for p in ost.encode(vf):
                out.mux(p)
        for p in ost.encode():
            out.mux(p)
    return dst


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    """Corpus: two real clips in sub-folders, a faceless clip, a corrupt file."""
    d = tmp_path_factory.mktemp("corpus")
    cut(shared_file("video/single_face.mp4"), d / "a" / "one.mp4", 6)
    cut(shared_file("video/speakers/VideoReTalking_face5.mp4"), d / "b" / "deep" / "two.mp4", 6)
    cut(shared_file("video/no_face.mp4"), d / "noface.mp4", 6)
    (d / "corrupt.mp4").write_bytes(shared_file("video/single_face.mp4").read_bytes()[:4000])
    return d


@pytest.fixture(scope="module")
def cluster():
    from dask.distributed import Client

    cl = B.local_cluster(2, dashboard=False, allowed_failures=1)
    client = Client(cl)
    client.register_plugin(B.single_thread_plugin())
    yield client
    client.close()
    cl.close()


def _rows(out: Path) -> list[dict]:
    rows, bad = B.read_manifest(out / B.MANIFEST_NAME)
    assert bad == 0
    return rows


def _temps(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if ".tmp" in p.name]


# --------------------------------------------------------------------------- no cluster
def test_find_videos_mirrors_layout_lists_and_refuses_clashes(tmp_path):
    (tmp_path / "in" / "x").mkdir(parents=True)
    for rel in ("in/a.mp4", "in/x/b.MOV", "in/x/.hidden.mp4", "in/notes.txt", "other/c.mp4"):
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"\0")
    lst = tmp_path / "other" / "list.txt"
    lst.write_text("# my list\nc.mp4\n\n../in/a.mp4\n")
    out = tmp_path / "in" / "out"  # inside the input folder: its files must not become inputs
    (out / "sub").mkdir(parents=True)
    (out / "sub" / "old.lipsync.mp4").write_bytes(b"\0")
    items = B.find_videos([tmp_path / "in", lst], out_dir=out)
    assert [(i.path.relative_to(tmp_path).as_posix(), i.rel) for i in items] == [
        ("in/a.mp4", "a"),
        ("in/x/b.MOV", "x/b"),
        ("other/c.mp4", "c"),
    ]
    (tmp_path / "in" / "a.mov").write_bytes(b"\0")
    with pytest.raises(NurbsfaceError, match="same outputs"):
        B.find_videos([tmp_path / "in"], out_dir=out)
    with pytest.raises(NurbsfaceError, match="no such file"):
        B.find_videos([tmp_path / "missing"])
    with pytest.raises(NurbsfaceError, match="--jobs"):
        B.BatchOptions(jobs=("lips", "dance"))


def test_manifest_torn_tail_lock_and_append(tmp_path):
    row = {"format": B.ROW_FORMAT, "version": 1, "rel": "a", "status": "done"}
    with B.Manifest(tmp_path) as man:
        man.append(row)
        man.append(row | {"rel": "b"})
        with pytest.raises(NurbsfaceError, match="locked"), B.Manifest(tmp_path):
            pass
    path = tmp_path / B.MANIFEST_NAME
    with open(path, "ab") as fh:  # a kill in mid-write
        fh.write(b'{"format": "nurbsface-batch-row", "rel": "c", "sta')
    rows, bad = B.read_manifest(path)
    assert [r["rel"] for r in rows] == ["a", "b"] and bad == 0
    with B.Manifest(tmp_path) as man:
        assert set(man.latest()) == {"a", "b"}
        man.append(row | {"rel": "c", "status": "failed"})
    rows, bad = B.read_manifest(path)
    assert [r["rel"] for r in rows] == ["a", "b", "c"] and bad == 0
    assert path.read_bytes().count(b"\n") == 3


# --------------------------------------------------------------------------- on the cluster
def test_batch_isolates_bad_videos_and_resumes(cluster, clips, tmp_path):
    out = tmp_path / "out"
    items = B.find_videos([clips], out_dir=out)
    assert sorted(i.rel for i in items) == ["a/one", "b/deep/two", "corrupt", "noface"]
    res = B.run_batch(items, out, cluster, options=B.BatchOptions(jobs=("lips",), csv=True))
    by = {r["rel"]: r for r in res.rows}
    assert set(by) == {"a/one", "b/deep/two", "corrupt", "noface"}
    assert by["a/one"]["status"] == by["b/deep/two"]["status"] == "done"
    assert by["corrupt"]["status"] == "failed" and "corrupt.mp4" in by["corrupt"]["error"]
    assert "no lips found" in by["noface"]["error"]
    assert all("\n" not in (r["error"] or "") for r in res.rows)
    assert by["a/one"]["figures"]["frames"] == 6
    assert by["a/one"]["figures"]["found_fraction"] > 0.5
    assert by["a/one"]["outputs"] == {"lips": "a/one.lips.json", "lips_csv": "a/one.lips.csv"}
    assert (out / "b" / "deep" / "two.lips.json").is_file()
    assert not list(out.glob("noface*")) and not list(out.glob("corrupt*"))  # nothing for failures
    assert not _temps(out)
    # the CLI on the same cluster: the two done videos are skipped, the two failed redone
    rc = cli_main(
        [
            "batch",
            str(clips),
            "--out-dir",
            str(out),
            "--csv",
            "--scheduler",
            cluster.scheduler.address,
            "--quiet",
        ]
    )
    assert rc == 2
    rows = _rows(out)
    assert len(rows) == 6 and sorted(r["rel"] for r in rows[4:]) == ["corrupt", "noface"]
    summ = json.loads((out / B.SUMMARY_JSON).read_text())
    assert summ["videos"] == 4 and summ["failed"] == 2
    assert [r["status"] for r in summ["rows"]] == [
        "failed",
        "failed",
        "done",
        "done",
    ]  # worst first
    assert {r["rel"]: r["this_run"] for r in summ["rows"]}["a/one"] is False
    # the good videos only (a list file), options changed (no CSV): both redone, exit 0
    good = clips / "good.txt"
    good.write_text("a/one.mp4\nb/deep/two.mp4\n")
    args = [
        "batch",
        str(good),
        "--out-dir",
        str(out),
        "--scheduler",
        cluster.scheduler.address,
        "--quiet",
    ]
    assert cli_main(args) == 0
    assert sorted(r["rel"] for r in _rows(out)[6:]) == ["a/one", "b/deep/two"]
    # a changed input (its mtime) is redone, the other skipped
    one = clips / "a" / "one.mp4"
    os.utime(one, ns=(one.stat().st_atime_ns, one.stat().st_mtime_ns + 10**9))
    assert cli_main(args) == 0
    assert [r["rel"] for r in _rows(out)[8:]] == ["a/one"]
    # --fail-fast: the first failure stops the batch, the video in flight is cancelled
    res = B.run_batch(items, tmp_path / "ff", cluster, fail_fast=True)
    assert res.stopped and res.rows[-1]["status"] == "failed"
    assert [r["status"] for r in res.rows[:-1]] == ["done"] * (len(res.rows) - 1)


def test_outputs_match_single_video_lips(cluster, clips, tmp_path):
    src = clips / "a" / "one.mp4"
    ref = tmp_path / "ref"
    ref.mkdir()
    assert (
        cli_main(
            [
                "lips",
                str(src),
                "--out",
                str(ref / "one.json"),
                "--csv",
                str(ref / "one.csv"),
                "--quiet",
            ]
        )
        == 0
    )
    out = tmp_path / "out"
    res = B.run_batch(
        B.find_videos([src]), out, cluster, options=B.BatchOptions(jobs=("lips",), csv=True)
    )
    assert res.rows[0]["status"] == "done"
    assert (out / "one.lips.json").read_bytes() == (ref / "one.json").read_bytes()
    assert (out / "one.lips.csv").read_bytes() == (ref / "one.csv").read_bytes()


def _kill_on(rel_to_kill: str):
    """A task that kills its worker process for one video (like the OOM killer would)."""
    return _KillTask(rel_to_kill)


class _KillTask:
    def __init__(self, rel: str):
        self.rel = rel

    def __call__(self, path, out_dir, rel, options):
        if rel == self.rel:
            os._exit(9)
        return B.process_video(path, out_dir, rel, options)


def test_worker_death_is_a_failed_row_not_retried_forever(cluster, clips, tmp_path):
    out = tmp_path / "out"
    items = B.find_videos([clips / "a", clips / "b"], out_dir=out)
    t = time.perf_counter()
    res = B.run_batch(items, out, cluster, task=_kill_on("deep/two"))
    by = {r["rel"]: r for r in res.rows}
    assert by["one"]["status"] == "done"  # never blamed: one video in flight per worker
    assert by["deep/two"]["status"] == "failed" and "worker" in by["deep/two"]["error"]
    assert time.perf_counter() - t < 60
    assert not (out / "deep" / "two.lips.json").exists() and not _temps(out)


@pytest.mark.slow
def test_all_jobs_match_the_single_video_commands(cluster, clips, tmp_path):
    src = tmp_path / "in" / "clip.mp4"
    cut(clips / "a" / "one.mp4", src, 3)
    out = tmp_path / "out"
    res = B.run_batch(
        B.find_videos([src]), out, cluster, options=B.BatchOptions(jobs=JOBS_ALL, head_size=96)
    )
    row = res.rows[0]
    assert row["status"] == "done", row["error"]
    assert set(row["figures"]["fidelity_median"]) == {"w", "h1", "h2", "gap"}
    # the single-video commands, writing beside the batch's outputs (projects store relative paths)
    assert (
        cli_main(
            [
                "lipsync",
                str(src),
                "--out",
                str(out / "ref.mp4"),
                "--report",
                str(out / "ref.json"),
                "--head-size",
                "96",
                "--quiet",
            ]
        )
        == 0
    )
    assert (
        cli_main(["new", str(out / "ref.project.json"), "--video", str(src), "--bake", "--quiet"])
        == 0
    )
    assert (
        cli_main(
            ["export", str(out / "ref.project.json"), "--glb", str(out / "ref.glb"), "--quiet"]
        )
        == 0
    )
    # the MP4 to within one grey level: `nurbsface lipsync` run twice no longer gives the same
    # bytes (its render/encode differs by +-1 at a few pixels), so frames are compared decoded
    a_frames, b_frames = _frames(out / "clip.lipsync.mp4"), _frames(out / "ref.mp4")
    assert len(a_frames) == len(b_frames) == 3
    for fa, fb in zip(a_frames, b_frames):
        d = np.abs(fa.astype(np.int16) - fb)
        assert d.max() <= 2 and d.mean() < 1e-3
    assert (out / "clip.project.json").read_bytes() == (out / "ref.project.json").read_bytes()
    assert (out / "clip.glb").read_bytes() == (out / "ref.glb").read_bytes()
    a = json.loads((out / "clip.lipsync.json").read_text())
    b = json.loads((out / "ref.json").read_text())
    assert a["median_error"] == b["median_error"] and a.keys() == b.keys()


JOBS_ALL = ("lips", "lipsync", "project", "glb")


def _frames(path: Path) -> list:
    import cv2

    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        out.append(f)
    cap.release()
    return out


def test_killed_batch_resumes_with_only_the_unfinished(cluster, clips, tmp_path):
    corpus = tmp_path / "corpus"
    base = [
        cut(shared_file("video/single_face.mp4"), tmp_path / "s.mp4", 20),
        cut(shared_file("video/speakers/VideoReTalking_face5.mp4"), tmp_path / "v.mp4", 20),
    ]
    names = [f"clip{i:02d}" for i in range(10)]
    for i, n in enumerate(names):
        (corpus / n[:5]).mkdir(parents=True, exist_ok=True)
        shutil.copyfile(base[i % 2], corpus / n[:5] / f"{n}.mp4")
    out = tmp_path / "out"
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "nurbsface.app.cli",
            "batch",
            str(corpus),
            "--out-dir",
            str(out),
            "--workers",
            "2",
            "--quiet",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    manifest = out / B.MANIFEST_NAME
    t = time.perf_counter()
    while time.perf_counter() - t < 90 and proc.poll() is None:
        if manifest.exists() and manifest.stat().st_size > 0:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err.decode()[-2000:]
    assert b"Traceback" not in err, err.decode()[-3000:]
    before = _rows(out)
    done_before = {r["rel"] for r in before if r["status"] == "done"}
    assert 1 <= len(done_before) < len(names), "the batch was not stopped midway"
    stamps = {r: (out / f"{r}.lips.json").stat().st_mtime_ns for r in done_before}
    # anything on disk that the manifest does not list is still a complete file, never a part
    for p in out.rglob("*.lips.json"):
        json.loads(p.read_text())
    with open(manifest, "ab") as fh:  # and the client died while writing a row
        fh.write(b'{"format": "nurbsface-batch-row", "rel": "clip0')
    rc = cli_main(
        [
            "batch",
            str(corpus),
            "--out-dir",
            str(out),
            "--scheduler",
            cluster.scheduler.address,
            "--quiet",
        ]
    )
    assert rc == 0
    after = _rows(out)[len(before) :]
    assert sorted(r["rel"] for r in after) == sorted(
        f"{n[:5]}/{n}" for n in names if f"{n[:5]}/{n}" not in done_before
    )
    assert all(r["status"] == "done" for r in after)
    assert {r: (out / f"{r}.lips.json").stat().st_mtime_ns for r in done_before} == stamps
    assert not _temps(out)
    summ = json.loads((out / B.SUMMARY_JSON).read_text())
    assert summ["videos"] == len(names) and summ["failed"] == 0
