"""``nurbsface batch INPUTS... --out-dir DIR [--jobs lips,lipsync,project,glb]`` on Dask.

INPUTS are videos, folders (searched recursively) or text files listing paths. Per video the
same outputs as the single-video commands, written under DIR mirroring the input layout
(core/batch.py says which and how). By default an embedded Dask ``LocalCluster`` with one
single-threaded worker process per core; ``--scheduler ADDRESS`` runs the same batch on an
existing Dask cluster (its workers need nurbsface installed and the inputs and DIR on a shared
filesystem at the same paths; docs/batch.md shows SLURM/PBS and Kubernetes).

Resumable: ``DIR/batch-manifest.jsonl`` records every finished video; a re-run redoes only what
failed, changed or never finished (``--force``: everything). Exit codes: 0 every video done,
1 bad arguments or input (one line), 2 at least one video failed (its row says why),
130 interrupted by Ctrl+C, 143 by SIGTERM (what finished is kept).
"""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

from nurbsface.app.cliargs import HelpFormatter
from nurbsface.core.errors import NurbsfaceError


def register(sub) -> None:
    p = sub.add_parser(
        "batch",
        help="run lips / lipsync / project / glb over many videos on Dask (resumable)",
        description=(
            "Process every video of INPUTS (video files, folders searched recursively, or text "
            "files listing paths) on a Dask cluster, one task per video, writing the same files "
            "as 'nurbsface lips' (<name>.lips.json, --csv <name>.lips.csv), 'lipsync' "
            "(<name>.lipsync.mp4 and its report <name>.lipsync.json), 'new --bake' "
            "(<name>.project.json) and 'export --glb' (<name>.glb) into DIR, mirroring the "
            "input folders. A manifest in DIR makes a re-run skip what is done; a summary "
            "table (batch-summary.csv/.json, worst videos first) is written at the end."
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="video, folder or list file")
    p.add_argument("--out-dir", required=True, type=Path, metavar="DIR", help="output folder")
    p.add_argument(
        "--jobs", default="lips", help="comma-separated jobs per video: lips, lipsync, project, glb"
    )
    p.add_argument("--csv", action="store_true", help="lips: also write the track as CSV")
    p.add_argument(
        "--calibrate", action="store_true", help="lipsync/project: fit the gains S to each video"
    )
    p.add_argument("--head-size", type=int, help="lipsync: side of the 3D panel in pixels")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run on this existing Dask scheduler (tcp://host:8786, or the JSON file "
        "of 'dask scheduler --scheduler-file') instead of a local cluster",
    )
    p.add_argument(
        "--workers", type=int, help="local cluster: worker processes, one per core if not given"
    )
    p.add_argument(
        "--memory-limit",
        default="auto",
        help="local cluster: memory per worker (e.g. 2GiB); a worker above it is "
        "restarted and its video reported failed",
    )
    p.add_argument(
        "--retries",
        type=int,
        default=1,
        help="local cluster: times a video whose worker died is tried again",
    )
    p.add_argument(
        "--in-flight",
        type=int,
        metavar="N",
        help="videos submitted at a time, the cluster's worker threads if not given "
        "(give more for an adaptive cluster that scales on pending work)",
    )
    p.add_argument("--force", action="store_true", help="redo videos already done")
    p.add_argument("--fail-fast", action="store_true", help="stop at the first failed video")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no table")
    p.set_defaults(func=run)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, delivered like Ctrl+C so the same clean-up runs."""


def _on_sigterm(signum, frame):
    raise _Terminated()


def _connect(args, out_dir: Path):
    """(client, cluster or None) for the arguments."""
    import logging

    from dask.distributed import Client

    from nurbsface.core import batch as B

    logging.getLogger("distributed").setLevel(logging.CRITICAL)
    if args.scheduler:
        sched = Path(args.scheduler).expanduser()
        try:
            if sched.suffix == ".json" and sched.is_file():  # dask scheduler --scheduler-file
                client = Client(scheduler_file=str(sched), timeout="20s")
            else:
                client = Client(args.scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise NurbsfaceError(f"--scheduler {args.scheduler}: cannot connect ({exc})") from None
        client.register_plugin(B.single_thread_plugin())
        return client, None
    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise NurbsfaceError(f"--workers must be in [1, 1024], got {args.workers}")
    if not 0 <= args.retries <= 100:
        raise NurbsfaceError(f"--retries must be in [0, 100], got {args.retries}")
    try:
        # workers' own log lines (tracebacks of connections closing at Ctrl+C) stay quiet:
        # every video's problem is its row's one-line error
        cluster = B.local_cluster(
            args.workers,
            memory_limit=args.memory_limit,
            allowed_failures=args.retries,
            silence_logs=logging.CRITICAL,
        )
    except ValueError as exc:
        raise NurbsfaceError(f"--memory-limit {args.memory_limit!r}: {exc}") from None
    client = Client(cluster)
    client.register_plugin(B.single_thread_plugin(ignore_sigint=True))
    return client, cluster


def _check_workers(client, out_dir: Path) -> None:
    """Workers that cannot see DIR (no shared filesystem) or lack nurbsface: one clear error."""
    import os

    seen = client.run(os.path.isdir, str(out_dir))
    blind = [w for w, ok in seen.items() if not ok]
    if blind:
        raise NurbsfaceError(
            f"{out_dir}: not visible to the Dask worker(s) {', '.join(blind[:3])}: "
            "the output folder must be on a filesystem shared with the workers"
        )


def _table(records: list[dict], limit: int) -> str:
    def pct(x):
        return "" if x is None else f"{x:.0f}%"

    def num(x, f="{:.2f}"):
        return "" if x is None else f.format(x)

    lines = [
        f"{'video':40s} {'status':7s} {'frames':>6s} {'found':>6s} {'conf':>5s} "
        f"{'fid w':>6s} {'fid gap':>7s} {'wall s':>6s}  error"
    ]
    for s in records[:limit]:
        lines.append(
            f"{str(s['rel'])[-40:]:40s} {s['status']:7s} {num(s['frames'], '{:d}'):>6s} "
            f"{pct(s['found_pct']):>6s} {num(s['median_confidence']):>5s} "
            f"{num(s['fidelity_w'], '{:.1%}'):>6s} {num(s['fidelity_gap'], '{:.1%}'):>7s} "
            f"{num(s['wall_s'], '{:.1f}'):>6s}  {s['error'][:100]}"
        )
    if len(records) > limit:
        lines.append(f"... {len(records) - limit} more in the summary files")
    return "\n".join(lines)


def run(args) -> int:
    from nurbsface.app.progressbar import TerminalProgress
    from nurbsface.core import batch as B

    if args.in_flight is not None and args.in_flight < 1:
        raise NurbsfaceError(f"--in-flight must be >= 1, got {args.in_flight}")
    options = B.BatchOptions(
        jobs=tuple(j.strip() for j in args.jobs.split(",") if j.strip()),
        csv=args.csv,
        calibrate=args.calibrate,
        head_size=args.head_size,
    )
    out_dir = args.out_dir.expanduser().resolve()
    if out_dir.exists() and not out_dir.is_dir():
        raise NurbsfaceError(f"{args.out_dir}: exists and is not a folder")
    items = B.find_videos(args.inputs, out_dir=out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    old_term = signal.signal(signal.SIGTERM, _on_sigterm)
    client = cluster = None
    t0 = time.perf_counter()
    try:
        client, cluster = _connect(args, out_dir)
        _check_workers(client, out_dir)
        n_workers = len(client.scheduler_info().get("workers", {}))
        where = args.scheduler or "local cluster"
        if not args.quiet:
            link = (
                client.dashboard_link
                if client.scheduler_info().get("services", {}).get("dashboard")
                else None
            )
            print(
                f"nurbsface batch: {len(items)} videos, jobs {','.join(options.jobs)}, "
                f"{where} with {n_workers} workers" + (f", dashboard {link}" if link else ""),
                file=sys.stderr,
            )

        nl = "\n" if sys.stderr.isatty() and not args.quiet else ""

        def on_row(row):
            if row.get("status") != "done":
                print(f"{nl}nurbsface: failed: {row.get('error')}", file=sys.stderr)

        with TerminalProgress("batch", enabled=not args.quiet) as bar:
            res = B.run_batch(
                items,
                out_dir,
                client,
                options=options,
                force=args.force,
                fail_fast=args.fail_fast,
                progress=bar,
                on_row=on_row,
                in_flight=args.in_flight,
            )
    except KeyboardInterrupt as exc:
        what = "terminated" if isinstance(exc, _Terminated) else "interrupted"
        print(
            f"\nnurbsface: batch {what}: finished videos are in {out_dir / B.MANIFEST_NAME}; "
            "run the same command again to do the rest",
            file=sys.stderr,
        )
        return 143 if isinstance(exc, _Terminated) else 130
    finally:
        # no second SIGTERM while closing; Ctrl+C again still stops the process
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        try:
            if client is not None:
                client.close(timeout=10)
            if cluster is not None:
                cluster.close(timeout=10)
        except Exception:  # the batch is over; a slow shutdown is not the user's problem
            pass
        signal.signal(signal.SIGTERM, old_term)
    records = B.summary_rows(res.rows, res.skipped)
    p_csv, _ = B.write_summary(out_dir, records, seconds=time.perf_counter() - t0)
    n_done = sum(r["status"] == "done" for r in res.rows)
    n_failed = len(res.failed)
    if res.bad_manifest_lines:
        print(
            f"nurbsface: warning: {out_dir / B.MANIFEST_NAME}: {res.bad_manifest_lines} "
            "unreadable line(s) ignored",
            file=sys.stderr,
        )
    if not args.quiet and records:
        print(_table(records, 15))
    rate = len(res.rows) / res.seconds if res.seconds > 0 and res.rows else 0.0
    print(
        f"{len(items)} videos: {n_done} done now, {len(res.skipped)} already done, "
        f"{n_failed} failed"
        + (", stopped at the first failure" if res.stopped else "")
        + f"; {res.seconds:.1f} s ({rate:.2f} videos/s) -> {p_csv}"
    )
    return 2 if n_failed or res.stopped else 0
