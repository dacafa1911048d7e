"""Interactive latency of the editor, as ratios against a bare render of the same mesh (issue 15).

Run under an X server (software OpenGL is what Xvfb gives):

    OMP_NUM_THREADS=1 xvfb-run -a -s "-screen 0 1920x1080x24" python benchmarks/editor.py [--repeat N]
        [--video ../shared/data/video/single_face.mp4] [--no-video]

In one run, on the built-in head in the real main window (1366x768, the docks as a user has them):

* ``bare render``: ``Viewport.render_now()`` of the main viewport with nothing changed (the
  baseline: what one frame of the head costs this renderer);
* ``slider drag``: an AU slider moved by one step (``QSlider.setValue`` as a drag does) until the
  head is rendered with it;
* ``expression click``: a mouse click on an expression button until rendered;
* ``muscle list click``: a mouse click on a row of the muscle list until the overlay and the
  influence highlight are rendered;
* ``lip-review scrub``: a click on the lip parameter plot (a new frame: the video frame, the
  contour, both heads) until rendered (needs the video's lip analysis, done once first);
  Followed by each view's own render time in a scrub (the main view, the panel's small view);
* ``lip-review scrub drag``: one mouse move with the button held across the lip plot (the main
  view shows the coarse head meanwhile), and ``its release``;
* scrubs (a click on the lip plot, the drag's release, an arrow key) show the main view's coarse
  head, and the full head follows once the playhead has rested ``Viewport.REFINE_MS``: ``full
  head once resting`` is that refinement's own cost (an idle-time render, not an answer to an
  input); ``arrow key step``: Right/Left with the review panel showing;
* ``playback``: frames shown per second while playing, with and without the review panel, against
  the video's own rate (with the panel: the frames its head was rendered with).

Each figure is the median wall time from the input event until the last render it causes, and the
median of its ratios to a bare render measured just before each repeat (so that the ratio does not
depend on how loaded the machine is). The goal under a software renderer: every interactive update
under 50 ms and playback at the video's rate.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=15)
    ap.add_argument(
        "--video", default=str(ROOT.parent / "shared" / "data" / "video" / "single_face.mp4")
    )
    ap.add_argument("--no-video", action="store_true", help="skip the lip-review figures")
    ap.add_argument(
        "--profile",
        default="",
        help="cProfile one interaction: slider|expression|muscle|scrub|playback (with the review panel)",
    )
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if not os.environ.get("DISPLAY"):
        print("needs an X server: run under xvfb-run -a", file=sys.stderr)
        return 2
    from PySide6.QtCore import QPoint, Qt
    from PySide6.QtTest import QTest
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance() or QApplication(sys.argv[:1])
    from nurbsface.app.main import create_window

    win = create_window(None)
    win.ask_on_close = False
    win.show()
    win.setGeometry(0, 0, 1366, 768)
    win.fit_to_screen()

    def pump(seconds=0.0):
        t = time.perf_counter()
        app.processEvents()
        while time.perf_counter() - t < seconds:
            app.processEvents()

    pump(0.5)
    vp = win.viewport
    hv = win.lip_panel.head_view
    for v in (vp, hv):  # the coarse heads are decimated in the background: not while timing
        job = getattr(v, "_lod_job", None)
        while job is not None and job[1].is_alive():
            pump(0.05)
    ctl = win.ctl
    ctl.flush()
    vp.render_now()

    def settle():
        """Process events until nothing is pending (the coalescing timers have all fired)."""
        for _ in range(50):
            app.processEvents()
            if not (
                ctl._deform_timer.isActive()
                or vp._timer.isActive()
                or hv._timer.isActive()
                or win._overlay_timer.isActive()
            ):
                break
        app.processEvents()

    def rest():
        """End any scrub's coarse hold (the full head back), as a resting playhead has."""
        vp.refine_now()
        hv.refine_now()
        settle()

    renders: dict[str, list] = {}
    counting = [""]

    def timed(action) -> float:
        """Seconds from ``action()`` (an input event) until its renders are done."""
        settle()
        if prof is not None and profiling[0]:
            prof.enable()
        r0 = vp.render_count + hv.render_count
        t0 = time.perf_counter()
        action()
        settle()
        dt = time.perf_counter() - t0
        if counting[0]:
            renders.setdefault(counting[0], []).append(vp.render_count + hv.render_count - r0)
        if prof is not None and profiling[0]:
            prof.disable()
        return dt

    profiling = [False]

    def bare_once() -> float:
        """One render of the full head alone in the same viewport (everything else hidden
        meanwhile, the coarse head too)."""
        state = {name: a.GetVisibility() for name, a in vp.plotter.actors.items()}
        for name, a in vp.plotter.actors.items():
            a.SetVisibility(name == "head")
        settle()
        t0 = time.perf_counter()
        vp.render_now()
        dt = time.perf_counter() - t0
        for name, a in vp.plotter.actors.items():
            a.SetVisibility(state.get(name, True))
        vp.render_now()
        return dt

    pair_ratios: dict[str, list] = {}

    def timed_pair(name, action) -> float:
        """Like timed(), with a bare render measured just before: the ratio of the pair does
        not depend on how loaded the machine is at that moment."""
        b = bare_once()
        counting[0] = name
        dt = timed(action)
        counting[0] = ""
        pair_ratios.setdefault(name, []).append(dt / b)
        return dt

    prof = None
    if args.profile:
        import cProfile

        prof = cProfile.Profile()

    def med(xs):
        return float(np.median(xs)) * 1e3

    n = args.repeat
    # the baseline: the same head in the same viewport with nothing else drawn
    bare = [bare_once() for _ in range(n)]
    with_overlay = med([timed(vp.render_now) for _ in range(n)])
    base = med(bare)
    n_tri = len(ctl.mesh.faces)
    print(
        f"built-in head: {ctl.mesh.n_vertices} vertices, {n_tri} triangles; viewport "
        f"{vp.width()}x{vp.height()} px; {n} repeats; medians"
    )
    print(f"{'bare render':28s} {base:7.1f} ms   1.00x  (baseline: the head alone)")
    # the same head without backface culling (how the viewport drew it before issue 15's work)
    cull_ratios = []
    for _ in range(max(3, n // 2)):
        b = bare_once()
        vp.head.set_backface_culling(False)
        nc = bare_once()
        vp.head.set_backface_culling(vp.BACKFACE_CULLING)
        cull_ratios.append(nc / b)
    print(
        f"{'bare render, no culling':28s} {'':7s}    {float(np.median(cull_ratios)):5.2f}x  "
        "(back faces drawn too)"
    )
    print(f"{'render with muscle overlay':28s} {with_overlay:7.1f} ms  {with_overlay / base:5.2f}x")
    results = {}

    def report(name, xs, goal_ms=50.0):
        m = med(xs)
        results[name] = m
        flag = "ok" if m <= goal_ms else f"goal {goal_ms:.0f} ms"
        pr = pair_ratios.get(name)
        ratio = float(np.median(pr)) if pr else m / base
        rc = renders.get(name)
        nr = f"{np.mean(rc):4.1f} renders" if rc else ""
        print(
            f"{name:28s} {m:7.1f} ms  {ratio:5.2f}x  p90 {np.percentile(xs, 90) * 1e3:6.1f} ms  "
            f"{nr}  {flag}"
        )

    # slider drag: one drag (sliderDown) of several steps; each step is one update
    win.dock_aus.raise_()
    pump(0.2)
    row = win.au_panel.rows[("au", "12")]
    profiling[0] = args.profile == "slider"
    xs = []
    row.slider.setSliderDown(True)
    for i in range(n):
        v = 100 + 37 * (i % 20)
        xs.append(timed_pair("slider drag (AU12)", lambda v=v: row.slider.setValue(v)))
    row.slider.setSliderDown(False)
    ctl.end_drag()
    report("slider drag (AU12)", xs)

    # expression click (real mouse click on the button)
    profiling[0] = args.profile == "expression"
    names = list(win.au_panel.expression_buttons)
    xs = []
    for i in range(n):
        b = win.au_panel.expression_buttons[names[i % len(names)]]
        xs.append(timed_pair("expression click", lambda b=b: QTest.mouseClick(b, Qt.LeftButton)))
    report("expression click", xs)

    # muscle list click (mouse click on the row's visual rect)
    profiling[0] = args.profile == "muscle"
    lw = win.muscle_panel.list
    xs = []
    for i in range(n):
        it = lw.item((5 + 7 * i) % lw.count())
        lw.scrollToItem(it)
        settle()
        c = lw.visualItemRect(it).center()
        xs.append(
            timed_pair(
                "muscle list click",
                lambda c=c: QTest.mouseClick(lw.viewport(), Qt.LeftButton, Qt.NoModifier, c),
            )
        )
    report("muscle list click", xs)
    ctl.select_muscle(None)
    settle()

    # playback without the review panel
    def playback(seconds=3.0):
        ctl.set_duration(max(ctl.timeline.duration, seconds + 0.5))
        ctl.set_time(0.0)
        settle()
        r0, h0 = vp.render_count, hv.render_count
        frames = ctl.lip.frames
        s0 = frames.seeks if frames is not None else 0
        shown = []
        ctl.timeChanged.connect(shown.append)
        if prof is not None and profiling[0]:
            prof.enable()
        ctl.play()
        pump(seconds)
        ctl.pause()
        if prof is not None and profiling[0]:
            prof.disable()
        ctl.timeChanged.disconnect(shown.append)
        settle()
        playback.seeks = (frames.seeks if frames is not None else 0) - s0
        playback.panel_fps = (hv.render_count - h0) / seconds
        return len(set(shown)) / seconds, (vp.render_count - r0) / seconds

    fps = ctl.timeline.fps
    f_shown, f_rend = playback()
    results["playback"] = f_shown
    print(
        f"{'playback (main view)':28s} {f_shown:7.1f} fps  (timeline {fps:g} fps; bare render alone "
        f"would allow {1e3 / base:.1f} fps)"
    )

    if not args.no_video and Path(args.video).is_file():
        print(f"analysing {Path(args.video).name} for the lip review (not timed)…", flush=True)
        win.file_import_video(args.video)
        t0 = time.perf_counter()
        while ctl.lip.busy and time.perf_counter() - t0 < 600:
            pump(0.1)
        pump(0.3)
        if ctl.lip.track is None:
            print("lip analysis failed: no review figures")
        else:
            win.dock_lips.show()
            win.dock_lips.raise_()
            pump(0.3)
            job = getattr(hv, "_lod_job", None)  # a view culled again for its shape decimates
            while job is not None and job[1].is_alive():  # its coarse head in the background
                pump(0.05)
            profiling[0] = args.profile == "scrub"
            plot = win.lip_panel.plot
            nf = len(ctl.lip.result.found)
            xs, refine = [], []
            for i in range(n):
                f = (3 + 11 * i) % max(nf - 1, 1)
                x = round(plot._x(f))
                y = plot.height() // 2
                rest()  # a single click from a resting playhead (the full head shown)
                xs.append(
                    timed_pair(
                        "lip-review scrub",
                        lambda x=x, y=y: QTest.mouseClick(
                            plot, Qt.LeftButton, Qt.NoModifier, QPoint(x, y)
                        ),
                    )
                )
                # the full head, REFINE_MS after the last scrub (timed here by ending the
                # wait at once: the refinement's own cost, not an answer to an input)
                refine.append(timed_pair("  full head once resting", vp.refine_now))
            report("lip-review scrub", xs)
            report("  full head once resting", refine)
            # stepping a frame with the arrow key while the review panel shows (the window
            # active, the focus on the viewport: a key press goes through the shortcut)
            win.activateWindow()
            vp.plotter.setFocus()
            pump(0.1)
            xs = []
            for i in range(n):
                rest()
                key = Qt.Key_Right if i % 2 == 0 else Qt.Key_Left
                xs.append(
                    timed_pair(
                        "arrow key step",
                        lambda key=key: QTest.keyClick(QApplication.focusWidget() or win, key),
                    )
                )
            report("arrow key step", xs)
            # where a scrub's time goes: each view's own render (a profile's per-call Render
            # time is the mean of the big main view's and the small panel's)
            split = {"main": [], "panel": []}
            take_main = split["main"].append
            take_panel = split["panel"].append
            for i in range(max(5, n // 2)):
                f = (7 + 13 * i) % max(nf - 1, 1)
                rest()
                vp.rendered.connect(take_main)
                hv.rendered.connect(take_panel)
                timed(
                    lambda f=f: QTest.mouseClick(
                        plot, Qt.LeftButton, Qt.NoModifier, QPoint(round(plot._x(f)), 20)
                    )
                )
                vp.rendered.disconnect(take_main)
                hv.rendered.disconnect(take_panel)
            mm, pm = med(split["main"]), med(split["panel"])
            print(
                f"{'  of which renders':28s} main view {mm:5.1f} ms ({mm / base:4.2f}x, "
                f"{vp.width()}x{vp.height()} px, "
                f"{'coarse' if vp.lod_active else 'full'} head), review panel {pm:5.1f} ms "
                f"({pm / base:4.2f}x, {hv.width()}x{hv.height()} px, "
                f"{'coarse' if hv.lod_active else 'full'} head)"
            )
            # a drag across the plot (button held): each move is one update of both views,
            # the main view's coarse head meanwhile; the release brings back its full head
            from PySide6.QtCore import QEvent, QPointF
            from PySide6.QtGui import QMouseEvent

            def move(x):
                p = QPointF(x, plot.height() // 2)
                ev = QMouseEvent(
                    QEvent.MouseMove,
                    p,
                    plot.mapToGlobal(p),
                    Qt.NoButton,
                    Qt.LeftButton,
                    Qt.NoModifier,
                )
                QApplication.sendEvent(plot, ev)

            y = plot.height() // 2
            QTest.mousePress(plot, Qt.LeftButton, Qt.NoModifier, QPoint(round(plot._x(2)), y))
            settle()
            xs = []
            for i in range(n):
                f = 3 + (i * 5) % max(nf - 4, 1)
                xs.append(timed_pair("lip-review scrub drag", lambda f=f: move(round(plot._x(f)))))
            report("lip-review scrub drag", xs)
            xs = [
                timed_pair(
                    "  its release",
                    lambda: QTest.mouseRelease(
                        plot, Qt.LeftButton, Qt.NoModifier, QPoint(round(plot._x(nf // 2)), y)
                    ),
                )
            ]
            report("  its release", xs)
            xs = [timed_pair("  then the full head", vp.refine_now)]
            report("  then the full head", xs)
            vfps = float(ctl.lip.track.fps)
            ctl.set_duration(max(ctl.timeline.duration, nf / vfps))
            profiling[0] = args.profile == "playback"
            f_shown, f_main = playback(min(3.0, nf / vfps - 0.2))
            # what the review watches: the frames the panel's head was rendered with (a
            # playhead frame replaced before its render was never on screen)
            f_seen = min(f_shown, playback.panel_fps)
            results["playback_review"] = f_seen
            print(
                f"{'playback (review panel)':28s} {f_seen:7.1f} fps  (video {vfps:g} fps, "
                f"timeline {ctl.timeline.fps:g} fps): playhead frames {f_shown:.1f}/s, the "
                f"panel's head rendered {playback.panel_fps:.1f}/s, the main view {f_main:.1f}/s; "
                f"{playback.seeks} video frames read on the GUI thread"
            )
    win.close()
    if prof is not None:
        import pstats

        pstats.Stats(prof).sort_stats("cumulative").print_stats(30)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
