"""The CLI over a matrix of bad inputs, run as a subprocess (issue 13).

For every case: exit code 1 (130 for Ctrl+C / SIGTERM), exactly one line on stderr naming the
right file, no traceback, every file that was in the folder before byte-identical afterwards, no
temporary left behind. Run it under xvfb-run like the other tests/app modules (the folder's
conftest needs an X server); the CLI subprocesses themselves get no DISPLAY. The whole module
takes about 1-3 minutes on a loaded 2-core machine (each case starts a Python process), so the
longer tests are marked slow; all of them run by default. The inputs (a 642-vertex head with landmarks, its project, tiny videos)
are made once per module in a temporary folder; each case runs in its own copy.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

TEMP_RE = re.compile(r"\.nf\d+-[A-Za-z0-9_]+\.tmp")


# --------------------------------------------------------------------------- helpers
def _env(**extra) -> dict:
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")
    }
    env.update(OMP_NUM_THREADS="1", PYTHONWARNINGS="", **extra)
    return env


def run_cli(args, cwd, timeout=120, env=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "nurbsface.app.cli", *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env or _env(),
    )


def snapshot(folder: Path) -> dict[str, str]:
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file() and not p.is_symlink() and not p.name.startswith("fifo"):
            out[str(p.relative_to(folder))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def temporaries(folder: Path) -> list[str]:
    return [str(p) for p in folder.rglob("*") if TEMP_RE.search(p.name)]


def check_failure(res, before, folder, name, code=1, extra=None):
    """The contract of a failed run."""
    err = res.stderr
    assert res.returncode == code, (res.returncode, err[-2000:], res.stdout[-500:])
    assert "Traceback" not in err, err[-3000:]
    lines = err.splitlines()
    assert len(lines) == 1, err[-2000:]
    assert name in lines[0], (name, lines[0])
    assert len(lines[0]) <= 600, len(lines[0])
    if extra:
        assert extra in lines[0], (extra, lines[0])
    assert snapshot(folder) == before, "a pre-existing file changed"
    assert temporaries(folder) == []


def write_video(path: Path, n=12, size=(64, 48), fps=10, gray=False, pts_ms=None):
    import av

    out = av.open(str(path), "w")
    s = out.add_stream("libx264", rate=fps)
    s.width, s.height = size
    s.pix_fmt = "yuv420p"
    s.codec_context.time_base = Fraction(1, 1000)
    s.options = {"g": "4"}
    for i in range(n):
        img = np.zeros((size[1], size[0], 3), np.uint8)
        img[..., 0] = (
            i * 8
        ) % 256  # the frame's index, readable back (tests/core/test_video_edges)
        img[..., 1] = 90
        img[size[1] // 3 :, :, 2] = 200
        if gray:
            img[:] = img.mean(axis=2, keepdims=True).astype(np.uint8)
        f = av.VideoFrame.from_ndarray(img, format="rgb24")
        f.pts = int(pts_ms[i]) if pts_ms is not None else int(i * 1000 / fps)
        f.time_base = Fraction(1, 1000)
        for p in s.encode(f):
            out.mux(p)
    for p in s.encode(None):
        out.mux(p)
    out.close()


def damage_middle(src: Path, dst: Path, lo=0.4, hi=0.6):
    data = bytearray(src.read_bytes())
    for k in range(int(len(data) * lo), int(len(data) * hi)):
        data[k] = (data[k] * 7 + 13) & 255
    dst.write_bytes(bytes(data))


def tiny_head(folder: Path) -> tuple[Path, Path]:
    """A 642-vertex ellipsoid 'head' (y up, facing +z) with the 17 landmarks."""
    import trimesh

    tm = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    V = tm.vertices * np.array([70.0, 100.0, 80.0])
    targets = {
        "forehead": (0, 60),
        "brow_inner_l": (12, 35),
        "brow_inner_r": (-12, 35),
        "brow_outer_l": (40, 33),
        "brow_outer_r": (-40, 33),
        "eye_inner_l": (12, 20),
        "eye_inner_r": (-12, 20),
        "eye_outer_l": (40, 20),
        "eye_outer_r": (-40, 20),
        "nose_tip": (0, -5),
        "mouth_corner_l": (22, -40),
        "mouth_corner_r": (-22, -40),
        "upper_lip_top": (0, -30),
        "upper_lip_bottom": (0, -38),
        "lower_lip_top": (0, -43),
        "lower_lip_bottom": (0, -50),
        "chin": (0, -75),
    }
    lm, used = {}, set()
    for k, (x, y) in targets.items():
        p = np.array([x, y, 80 * np.sqrt(max(1 - (x / 70) ** 2 - (y / 100) ** 2, 0.0))])
        for i in np.argsort(np.linalg.norm(V - p, axis=1)):
            if int(i) not in used:
                lm[k] = int(i)
                used.add(int(i))
                break
    obj = folder / "head.obj"
    with open(obj, "w") as fh:
        fh.writelines(f"v {x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in V)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in tm.faces)
    lmp = folder / "head.landmarks.json"
    lmp.write_text(json.dumps({"format": "nurbsface-landmarks", "version": 1, "landmarks": lm}))
    return obj, lmp


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    """The inputs every case copies: head.obj + landmarks, p.json (its project, 3 frames),
    long.json (40 frames), v.mp4 (colour), gray.mp4, bad.mp4 (damaged middle), notes.txt,
    exists.* (outputs that must survive)."""
    w = tmp_path_factory.mktemp("world")
    tiny_head(w)
    res = run_cli(
        [
            "new",
            "p.json",
            "--mesh",
            "head.obj",
            "--landmarks",
            "head.landmarks.json",
            "--fps",
            "10",
            "--duration",
            "0.3",
            "--quiet",
        ],
        w,
    )
    assert res.returncode == 0, res.stderr
    d = json.loads((w / "p.json").read_text())
    d["timeline"]["tracks"] = [
        {
            "kind": "au",
            "target": "12",
            "keys": [
                {"time": 0.0, "value": 0.0, "interp": "linear"},
                {"time": 0.2, "value": 1.0, "interp": "linear"},
            ],
        }
    ]
    (w / "p.json").write_text(json.dumps(d, indent=1))
    d["timeline"]["duration"] = 4.0
    (w / "long.json").write_text(json.dumps(d, indent=1))
    write_video(w / "v.mp4")
    write_video(w / "gray.mp4", gray=True)
    write_video(w / "cfr60.mp4", n=60, fps=25)
    damage_middle(w / "cfr60.mp4", w / "bad.mp4")
    (w / "notes.txt").write_text("the user's notes\n")
    for name in ("exists.png", "exists.json", "exists.mp4", "exists.csv", "exists.glb"):
        (w / name).write_bytes(b"precious " + name.encode())
    return w


@pytest.fixture
def case(world, tmp_path) -> Path:
    d = tmp_path / "case"
    shutil.copytree(world, d)
    return d


def project_variant(case: Path, name: str, mutate) -> str:
    d = json.loads((case / "p.json").read_text())
    mutate(d)
    (case / name).write_text(json.dumps(d))
    return name


def _lip_frame(i, found=True, w=30.0):
    d = {
        "frame": i,
        "time": i / 10,
        "found": found,
        "w": w,
        "h1": 8.0,
        "h2": 9.0,
        "x_off": 0.0,
        "delta": 0.0,
        "skew": 0.0,
        "angle_deg": 0.0,
        "center": [50.0, 60.0],
        "gap": 2.0,
        "confidence": 0.9,
    }
    if not found:
        for k in ("w", "h1", "h2", "x_off", "delta", "skew", "angle_deg", "center", "gap"):
            d[k] = None
    return d


def _with_lips(frames, neutral=None, frame_size=(100, 100)):
    def mutate(d):
        d["timeline"]["lip_source"] = {
            "enabled": True,
            "offset": 0.0,
            "track": {
                "embedded": {
                    "format": "nurbsface-liptrack",
                    "version": 1,
                    "video": "v.mp4",
                    "fps": 10.0,
                    "frame_size": list(frame_size),
                    "frames": frames,
                }
            },
        }
        d["gains"]["neutral_frame"] = neutral

    return mutate


# --------------------------------------------------------------------------- the matrix
def _files(case: Path) -> None:
    """Extra inputs some cases need."""
    (case / "empty.json").write_bytes(b"")
    (case / "junk.json").write_bytes(b"\x00\xff\xfe garbage \x01")
    text = (case / "p.json").read_text()
    (case / "trunc.json").write_text(text[: len(text) // 2])
    (case / "nan.json").write_text('{"format": "nurbsface-project", "version": NaN}')
    (case / "deep.json").write_text("[" * 100000)
    d = json.loads(text)
    d["version"] = 99
    (case / "v99.json").write_text(json.dumps(d))
    (case / "outdir").mkdir()
    (case / "dir.png").mkdir()
    obj = (case / "head.obj").read_text()
    (case / "bigidx.obj").write_text(obj + "f 1 2 100000000000000000000\n")
    lm = json.loads((case / "head.landmarks.json").read_text())
    up = dict(lm)
    up["landmarks"] = dict(lm["landmarks"])
    for k in ("upper_lip_bottom", "lower_lip_top"):
        up["landmarks"][k] = lm["landmarks"]["forehead"]
    (case / "mouth_up.landmarks.json").write_text(json.dumps(up))
    same = dict(lm)
    same["landmarks"] = dict(lm["landmarks"])
    same["landmarks"]["mouth_corner_r"] = lm["landmarks"]["mouth_corner_l"]
    (case / "corners.landmarks.json").write_text(json.dumps(same))
    os.mkfifo(case / "fifo.obj")
    os.mkfifo(case / "fifo.landmarks.json")
    os.mkfifo(case / "fifo.mp4")
    os.mkfifo(case / "fifo.json")
    # a 'head' whose triangles all have zero area (degenerate: no numpy warnings on stderr)
    flat = case / "flat.obj"
    flat.write_text(obj.split("f ", 1)[0] + "".join(f"f {i} {i} {i + 1}\n" for i in range(1, 600)))


P = "p.json"

CASES: list[tuple[str, list[str], str]] = [
    # ---- loaders (these already worked: kept so they stay so)
    ("missing-project", ["export", "nope.json", "--csv", "o.csv"], "nope.json"),
    ("empty-project", ["export", "empty.json", "--csv", "o.csv"], "empty.json"),
    ("junk-project", ["export", "junk.json", "--csv", "o.csv"], "junk.json"),
    ("truncated-project", ["export", "trunc.json", "--csv", "o.csv"], "trunc.json"),
    ("nan-project", ["export", "nan.json", "--csv", "o.csv"], "nan.json"),
    ("deep-project", ["animate", "deep.json", "--out", "o.mp4"], "deep.json"),
    ("version-project", ["export", "v99.json", "--csv", "o.csv"], "v99.json"),
    ("missing-video", ["lips", "nope.mp4", "--out", "t.json"], "nope.mp4"),
    ("text-video", ["lips", "notes.txt", "--out", "t.json"], "notes.txt"),
    # ---- 2: no output over an input
    ("lipsync-out-is-video", ["lipsync", "v.mp4", "--out", "v.mp4", "--force"], "v.mp4"),
    ("lips-csv-is-out", ["lips", "v.mp4", "--out", "t.json", "--csv", "t.json"], "t.json"),
    ("lips-out-is-video", ["lips", "v.mp4", "--out", "v.mp4", "--force"], "v.mp4"),
    ("export-csv-is-project", ["export", P, "--csv", P, "--force"], P),
    ("export-glb-is-mesh", ["export", P, "--glb", "head.obj", "--force"], "head.obj"),
    ("export-png-seq-is-project", ["export", P, "--png-seq", P, "--force"], P),
    ("animate-out-is-project", ["animate", P, "--out", P, "--force"], P),
    (
        "new-over-its-mesh",
        ["new", "head.obj", "--mesh", "head.obj", "--landmarks", "head.landmarks.json", "--force"],
        "head.obj",
    ),
    (
        "lipsync-report-is-project",
        ["lipsync", "v.mp4", "--out", "o.mp4", "--project", P, "--report", P, "--force"],
        P,
    ),
    (
        "lipsync-out-is-projects-mesh",
        ["lipsync", "v.mp4", "--out", "head.obj", "--project", P, "--force"],
        "head.obj",
    ),
    # ---- 3: one overwrite rule, outputs checked before the work
    ("render-exists", ["render", "--out", "exists.png", "--size", "32x32"], "exists.png"),
    ("lips-exists", ["lips", "v.mp4", "--out", "exists.json"], "exists.json"),
    (
        "lips-overlay-exists",
        ["lips", "v.mp4", "--out", "t.json", "--overlay", "exists.mp4"],
        "exists.mp4",
    ),
    ("lipsync-exists", ["lipsync", "v.mp4", "--out", "exists.mp4"], "exists.mp4"),
    ("animate-exists", ["animate", P, "--out", "exists.mp4"], "exists.mp4"),
    ("export-exists", ["export", P, "--csv", "o.csv", "--glb", "exists.glb"], "exists.glb"),
    ("new-exists", ["new", "exists.json"], "exists.json"),
    ("render-no-folder", ["render", "--out", "nodir/x.png", "--size", "32x32"], "nodir"),
    (
        "render-folder-is-file",
        ["render", "--out", "notes.txt/x.png", "--size", "32x32"],
        "notes.txt",
    ),
    ("lips-no-folder", ["lips", "v.mp4", "--out", "t.json", "--csv", "nodir/t.csv"], "nodir"),
    ("export-seq-is-file", ["export", P, "--obj-seq", "notes.txt", "--force"], "notes.txt"),
    ("export-two-same", ["export", P, "--csv", "c.csv", "--glb", "c.csv"], "c.csv"),
    ("render-all-no-parent", ["render", "--all-expressions", "--out-dir", "a/b/c"], "a/b/c"),
    # ---- 5: projects that load never crash later
    ("unknown-au-key", ["export", "au_key.json", "--csv", "o.csv"], "au_key.json"),
    (
        "unknown-au-event",
        ["animate", "au_event.json", "--out", "o.mp4", "--size", "32x32"],
        "au_event.json",
    ),
    ("neutral-frame-out-of-range", ["export", "nf_range.json", "--csv", "o.csv"], "nf_range.json"),
    ("neutral-frame-no-lips", ["export", "nf_nolips.json", "--glb", "o.glb"], "nf_nolips.json"),
    ("zero-size-lip-track", ["export", "lip_zero.json", "--csv", "o.csv"], "lip_zero.json"),
    ("bad-embedded-lip-track", ["export", "lip_bad.json", "--csv", "o.csv"], "lip_bad.json"),
    # ---- 6: bounded resources
    ("day-at-1000fps", ["export", "day.json", "--csv", "o.csv"], "day.json"),
    ("hour-at-1000fps", ["animate", "hour.json", "--out", "o.mp4", "--fps", "1000"], "--fps"),
    ("long-path", ["export", "x" * 5000 + ".json", "--csv", "o.csv"], "xxxxxxxx"),
    (
        "huge-landmarks",
        ["render", "--mesh", "head.obj", "--landmarks", "huge.landmarks.json", "--out", "o.png"],
        "huge.landmarks.json",
    ),
    # ---- 7: values the CLI accepts and then crashed on
    ("render-out-no-suffix", ["render", "--out", "x"], "--out"),
    ("render-out-folder", ["render", "--out", "dir.png", "--size", "32x32"], "dir.png"),
    ("render-out-dir-slash", ["render", "--out", "outdir/"], "outdir"),
    ("obj-face-index-1e20", ["render", "--mesh", "bigidx.obj", "--out", "o.png"], "bigidx.obj"),
    (
        "landmarks-mouth-above-eyes",
        [
            "render",
            "--mesh",
            "head.obj",
            "--landmarks",
            "mouth_up.landmarks.json",
            "--out",
            "o.png",
        ],
        "mouth_up.landmarks.json",
    ),
    (
        "landmarks-corners-same-vertex",
        ["new", "n.json", "--mesh", "head.obj", "--landmarks", "corners.landmarks.json"],
        "corners.landmarks.json",
    ),
    ("animate-fps-nan", ["animate", P, "--out", "o.mp4", "--fps", "nan"], "--fps"),
    ("animate-fps-0", ["animate", P, "--out", "o.mp4", "--fps", "0"], "--fps"),
    ("animate-fps-inf", ["animate", P, "--out", "o.mp4", "--fps", "inf"], "--fps"),
    ("export-fps-neg", ["export", P, "--csv", "o.csv", "--fps", "-5"], "--fps"),
    ("new-fps-nan", ["new", "n.json", "--fps", "nan"], "--fps"),
    ("new-duration-neg", ["new", "n.json", "--duration", "-1"], "--duration"),
    (
        "lipsync-head-size-neg",
        ["lipsync", "v.mp4", "--out", "o.mp4", "--head-size", "-10"],
        "--head-size",
    ),
    (
        "lipsync-head-size-huge",
        ["lipsync", "v.mp4", "--out", "o.mp4", "--head-size", "100000"],
        "--head-size",
    ),
    ("render-size-zero", ["render", "--out", "o.png", "--size", "0x0"], "--size"),
    (
        "render-intensity-nan",
        ["render", "--out", "o.png", "--expression", "happiness", "--intensity", "nan"],
        "--intensity",
    ),
    ("render-au-nan", ["render", "--out", "o.png", "--au", "12=nan"], "--au"),
    (
        "export-max-targets-0",
        ["export", P, "--glb", "o.glb", "--baked", "--max-targets", "0"],
        "--max-targets",
    ),
    # ---- 8: the command line
    ("mistyped-command", ["rendr", "--out", "o.png"], "did you mean 'render'"),
    # ---- 9: video
    ("grayscale-video", ["new", "n.json", "--video", "gray.mp4", "--quiet"], "gray.mp4"),
    # ---- 10: paths in project files
    ("project-mesh-device", ["export", "dev.json", "--csv", "o.csv"], "dev.json"),
    ("project-mesh-fifo", ["export", "fifo_mesh.json", "--csv", "o.csv"], "fifo_mesh.json"),
    ("project-landmarks-fifo", ["export", "fifo_lm.json", "--csv", "o.csv"], "fifo_lm.json"),
    ("project-lip-track-folder", ["export", "lip_dir.json", "--csv", "o.csv"], "lip_dir.json"),
    ("render-mesh-fifo", ["render", "--mesh", "fifo.obj", "--out", "o.png"], "fifo.obj"),
    ("lips-video-fifo", ["lips", "fifo.mp4", "--out", "t.json"], "fifo.mp4"),
    (
        "lipsync-track-fifo",
        ["lipsync", "v.mp4", "--out", "o.mp4", "--track", "fifo.json"],
        "fifo.json",
    ),
]

EXTRA = {"grayscale-video": "grayscale"}


def _variants(case: Path) -> None:
    _files(case)
    project_variant(
        case,
        "au_key.json",
        lambda d: d["timeline"]["tracks"].append(
            {
                "kind": "au",
                "target": "999",
                "keys": [{"time": 0.0, "value": 1.0, "interp": "linear"}],
            }
        ),
    )
    project_variant(
        case,
        "au_event.json",
        lambda d: d["timeline"]["events"].append(
            {
                "au": "zz",
                "start": 0.0,
                "apex_start": 0.05,
                "apex_end": 0.1,
                "end": 0.15,
                "intensity": 1.0,
            }
        ),
    )
    project_variant(
        case,
        "mus_key.json",
        lambda d: d["timeline"]["tracks"].append(
            {
                "kind": "muscle",
                "target": "no_such_muscle",
                "keys": [{"time": 0.0, "value": 1.0, "interp": "linear"}],
            }
        ),
    )
    project_variant(case, "nf_range.json", _with_lips([_lip_frame(0), _lip_frame(1)], 10**6))
    project_variant(
        case, "nf_nolips.json", _with_lips([_lip_frame(0, found=False), _lip_frame(1)], 0)
    )
    project_variant(
        case, "lip_zero.json", _with_lips([_lip_frame(0, w=0.0), _lip_frame(1, w=0.0)], 0)
    )
    project_variant(case, "lip_bad.json", _with_lips([{"frame": "x"}]))
    project_variant(case, "day.json", lambda d: d["timeline"].update(fps=1000.0, duration=86400.0))
    project_variant(case, "hour.json", lambda d: d["timeline"].update(fps=25.0, duration=3600.0))
    project_variant(case, "dev.json", lambda d: d.__setitem__("mesh", "/dev/zero"))
    project_variant(case, "fifo_mesh.json", lambda d: d.__setitem__("mesh", "fifo.obj"))
    project_variant(
        case, "fifo_lm.json", lambda d: d.__setitem__("landmarks", {"path": "fifo.landmarks.json"})
    )
    project_variant(
        case,
        "lip_dir.json",
        lambda d: d["timeline"].__setitem__(
            "lip_source", {"enabled": True, "offset": 0.0, "track": {"path": "outdir"}}
        ),
    )


@pytest.mark.parametrize("name,args,expect", CASES, ids=[c[0] for c in CASES])
def test_bad_input(case, name, args, expect):
    _variants(case)
    before = snapshot(case)
    if name == "huge-landmarks":  # sparse: 64 MB of nothing (made after the snapshot, not hashed)
        with open(case / "huge.landmarks.json", "wb") as fh:
            fh.truncate(64 * 1024 * 1024)
    res = run_cli(args, case, timeout=60)
    if name == "huge-landmarks":
        (case / "huge.landmarks.json").unlink()
    check_failure(res, before, case, expect, extra=EXTRA.get(name))


# --------------------------------------------------------------------------- successes
@pytest.mark.slow
def test_output_folder_keeps_what_was_there(case):
    """Item 1: --obj-seq into the project's own folder with --force adds the frames and
    deletes nothing (it used to delete the project, its video and the notes)."""
    proj = case / "proj"
    proj.mkdir()
    for n in ("p.json", "v.mp4", "notes.txt", "head.obj", "head.landmarks.json"):
        shutil.copy(case / n, proj / n)
    (proj / "frame_00001.obj").write_text("an old frame")
    before = snapshot(proj)
    res = run_cli(["export", "proj/p.json", "--obj-seq", "proj", "--force", "--quiet"], case)
    assert res.returncode == 0, res.stderr
    after = snapshot(proj)
    for k, v in before.items():
        if k != "frame_00001.obj":
            assert after[k] == v, k
    assert sorted(after) == sorted(
        [
            "p.json",
            "v.mp4",
            "notes.txt",
            "head.obj",
            "head.landmarks.json",
            "frame_00000.obj",
            "frame_00001.obj",
            "frame_00002.obj",
        ]
    )
    assert (proj / "frame_00001.obj").read_text() != "an old frame"
    # without --force the frames already there are refused, nothing changes
    before = snapshot(case)
    res = run_cli(["export", "proj/p.json", "--obj-seq", "proj", "--quiet"], case)
    check_failure(res, before, case, "proj")
    assert temporaries(case) == []


def test_bom_project_is_accepted(case):
    """Item 11: a project saved with a UTF-8 byte-order mark loads."""
    (case / "bom.json").write_bytes(b"\xef\xbb\xbf" + (case / "p.json").read_bytes())
    res = run_cli(["export", "bom.json", "--csv", "o.csv", "--quiet"], case)
    assert res.returncode == 0, res.stderr
    assert (case / "o.csv").read_text().startswith("frame,time")


@pytest.mark.slow
def test_degenerate_mesh_gives_no_warning_flood(case):
    """Item 11: zero-area triangles everywhere: at most one line, no numpy RuntimeWarning."""
    _files(case)
    res = run_cli(
        [
            "render",
            "--mesh",
            "flat.obj",
            "--landmarks",
            "head.landmarks.json",
            "--out",
            "o.png",
            "--size",
            "32x32",
            "--expression",
            "happiness",
        ],
        case,
    )
    assert "Traceback" not in res.stderr and "Warning" not in res.stderr, res.stderr[-2000:]
    assert len(res.stderr.splitlines()) <= 1
    assert res.returncode in (0, 1)


def test_grayscale_video_gets_the_colour_hint(case):
    """Item 9: 'no lips found' says that lips need colour when the video has none."""
    res = run_cli(["lips", "gray.mp4", "--out", "t.json", "--quiet"], case)
    assert res.returncode == 2, res.stderr
    assert "no lips found" in res.stderr and "grayscale" in res.stderr, res.stderr


@pytest.mark.slow
def test_damaged_video_is_decoded_past_the_damage(case):
    """Item 9: a damaged stretch in the middle: the frames after it are read, the loss is told."""
    res = run_cli(["lips", "bad.mp4", "--out", "t.json", "--quiet"], case)
    assert res.returncode in (0, 2), res.stderr
    assert "Traceback" not in res.stderr
    assert re.search(r"bad\.mp4: \d+ damaged frames? could not be decoded", res.stderr), res.stderr
    track = json.loads((case / "t.json").read_text())
    assert len(track["frames"]) == 60  # the whole length, not the 27 before the damage
    assert temporaries(case) == []


def test_unreachable_display_is_one_line(case):
    """Item 8: DISPLAY set but nothing answers: say so before Qt aborts."""
    before = snapshot(case)
    res = run_cli([], case, env=_env(DISPLAY=":93"), timeout=60)
    check_failure(res, before, case, "cannot open the display ':93'", extra="xvfb-run")


def test_unknown_command_without_a_near_one(case):
    before = snapshot(case)
    res = run_cli(["frobnicate"], case)
    check_failure(res, before, case, "unknown command 'frobnicate'")


def test_usage_error_is_one_line(case):
    before = snapshot(case)
    res = run_cli(["export", P, "--no-such-option"], case)
    check_failure(res, before, case, "--no-such-option")


# --------------------------------------------------------------------------- signals
def _spawn(args, cwd):
    return subprocess.Popen(
        [sys.executable, "-m", "nurbsface.app.cli", *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
    )


def _wait_for_handlers(p, timeout=30.0) -> None:
    """Wait until the child catches SIGTERM (its handlers are in: the first thing the CLI does;
    before that the Python interpreter itself is still starting)."""
    deadline = time.time() + timeout
    while time.time() < deadline and p.poll() is None:
        try:
            for line in Path(f"/proc/{p.pid}/status").read_text().splitlines():
                if (
                    line.startswith("SigCgt:")
                    and int(line.split()[1], 16) >> (signal.SIGTERM - 1) & 1
                ):
                    return
        except OSError:
            return
        time.sleep(0.005)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
@pytest.mark.parametrize("delay", [0.0, 0.3, 0.8])
@pytest.mark.parametrize("cmd", ["render", "png-seq"])
def test_interrupt_is_clean(case, sig, delay, cmd):
    """Item 8 and 4: Ctrl+C or SIGTERM at any moment (VTK being imported included): exit 130,
    'interrupted', the old outputs intact, no temporary left."""
    (case / "seq").mkdir()
    (case / "seq" / "frame_00000.png").write_bytes(b"old frame")
    if cmd == "render":
        args = ["render", "--out", "exists.png", "--size", "64x64", "--force"]
    else:
        args = [
            "export",
            "long.json",
            "--png-seq",
            "seq",
            "--csv",
            "exists.csv",
            "--size",
            "32x32",
            "--force",
            "--quiet",
        ]
    before = snapshot(case)
    p = _spawn(args, case)
    _wait_for_handlers(p)
    time.sleep(delay)  # 0: VTK, numpy, the project are still being imported and read
    p.send_signal(sig)
    out, err = p.communicate(timeout=60)
    res = subprocess.CompletedProcess(args, p.returncode, out, err)
    if p.returncode == 0:  # finished before the signal came: nothing to check here
        pytest.skip("the command finished before the signal")
    check_failure(res, before, case, "interrupted", code=130)


@pytest.mark.slow
def test_stale_temporaries_of_a_kill_are_cleaned(case):
    """Item 4: SIGKILL leaves temporaries; the next run removes them (and ignores them)."""
    args = ["export", "long.json", "--obj-seq", "seq", "--csv", "exists.csv", "--force", "--quiet"]
    p = _spawn(args, case)
    deadline = time.time() + 30
    while not temporaries(case) and time.time() < deadline and p.poll() is None:
        time.sleep(0.02)
    p.kill()
    p.communicate(timeout=30)
    assert temporaries(case), "no temporary seen before the kill"
    assert (case / "exists.csv").read_bytes() == b"precious exists.csv"
    res = run_cli(args, case)
    assert res.returncode == 0, res.stderr
    assert temporaries(case) == []
    assert (case / "exists.csv").read_text().startswith("frame,time")
