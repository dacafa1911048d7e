"""Compare a lip track with a reference measurement (``*.mediapipe.json`` of shared/data/video).

The reference gives per frame ``face``, ``half_width``, ``h_upper`` (upper-lip height at the
centre line), ``h_lower``, ``inner_gap``. :func:`compare_track` returns the accuracy figures of
issue 4: median relative error of w, median absolute errors of h1/h2/gap as fractions of the
reference mouth width (2·half_width), the correlation over time of the total opening, and the
presence rates.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FileFormatError

__all__ = ["load_reference", "compare_track", "format_row"]


def load_reference(path) -> list[dict]:
    p = Path(path)
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
        frames = d["frames"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise FileFormatError(p, f"not a reference lip file ({exc})") from None
    return frames


def compare_track(track, ref_frames: list[dict], noface_from: int | None = None) -> dict:
    """Accuracy of ``track`` (a LipTrack) against reference frames.

    Returns a dict: ``n_face``, ``found_rate`` (of reference face frames), ``n_noface``,
    ``rejected_rate`` (no-face frames reported not found; frames without a reference face, or
    from ``noface_from`` on), ``w_rel`` median |w − ref|/ref, ``h1_mid`` median |h1_mid −
    h_upper|/(2 ref w), ``h1_peak`` the same with Liew's peak h1, ``h2``, ``gap`` likewise,
    ``corr`` Pearson correlation of h1_mid+h2+gap vs h_upper+h_lower+inner_gap.
    """
    by = {f.frame: f for f in track.frames}
    face: list[tuple[dict, Any]] = []
    noface: list[tuple[dict, Any]] = []
    for r in ref_frames:
        i = int(r["frame"])
        is_face = bool(r.get("face")) and (noface_from is None or i < noface_from)
        (face if is_face else noface).append((r, by.get(i)))
    found = [(r, f) for r, f in face if f is not None and f.found]
    out: dict[str, Any] = {
        "n_face": len(face),
        "n_noface": len(noface),
        "found_rate": len(found) / len(face) if face else float("nan"),
        "rejected_rate": (
            sum(1 for _, f in noface if f is None or not f.found) / len(noface)
            if noface
            else float("nan")
        ),
    }
    if found:
        R = np.array(
            [[r["half_width"], r["h_upper"], r["h_lower"], r["inner_gap"]] for r, _ in found]
        )
        T = np.array(
            [[f.w, f.h1_mid if f.h1_mid is not None else f.h1, f.h2, f.gap, f.h1] for _, f in found]
        )
        mw = 2 * R[:, 0]
        out["w_rel"] = float(np.median(np.abs(T[:, 0] - R[:, 0]) / R[:, 0]))
        out["h1_mid"] = float(np.median(np.abs(T[:, 1] - R[:, 1]) / mw))
        out["h1_peak"] = float(np.median(np.abs(T[:, 4] - R[:, 1]) / mw))
        out["h2"] = float(np.median(np.abs(T[:, 2] - R[:, 2]) / mw))
        out["gap"] = float(np.median(np.abs(T[:, 3] - R[:, 3]) / mw))
        a = T[:, 1] + T[:, 2] + T[:, 3]
        b = R[:, 1] + R[:, 2] + R[:, 3]
        out["corr"] = (
            float(np.corrcoef(a, b)[0, 1]) if a.std() > 0 and b.std() > 0 else float("nan")
        )
        out["bias"] = {
            k: float(np.median((T[:, j] - R[:, j]) / mw))
            for j, k in ((0, "w"), (1, "h1_mid"), (2, "h2"), (3, "gap"))
        }
    return out


def format_row(name: str, m: dict) -> str:
    def pc(k):
        v = m.get(k)
        return "   -  " if v is None or v != v else f"{100 * v:5.1f}%"

    corr = m.get("corr")
    return (
        f"{name:28s} found {pc('found_rate')} rejected {pc('rejected_rate')} | w {pc('w_rel')}"
        f" h1 {pc('h1_mid')} (peak {pc('h1_peak')}) h2 {pc('h2')} gap {pc('gap')} corr "
        + ("  -  " if corr is None or corr != corr else f"{corr:5.3f}")
    )
