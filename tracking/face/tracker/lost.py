"""Is the face still there? Per-frame confidence and the lost-track test, from the fit's residuals.

After a frame's fit each view reports (:class:`~tracking.face.tracker.solver.ViewStats`) the
robust noise level of its residuals, the share of its usable samples the robust weights kept
(inliers), the share of the model's samples it could use at all (inside the image and facing the
camera) and the normalised correlation between its warped and predicted textures. A view whose
face is covered (a hand, a cup) or gone keeps few inliers, correlates badly and shows a noise
level well above what the take's well-tracked frames had (:class:`ResidualHistory` keeps that
per camera). :func:`assess` turns these into a confidence in [0, 1] per frame (the best view's:
one camera that sees the face is enough) and calls the track lost below
:data:`LOST_CONFIDENCE`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from tracking.face.tracker.solver import ViewStats

__all__ = ["Assessment", "ResidualHistory", "assess", "view_confidence", "LOST_CONFIDENCE"]

#: Below this confidence the track is lost (the frame is written untracked and the face is looked for again).
LOST_CONFIDENCE = 0.3


@dataclass(frozen=True)
class Assessment:
    """A frame's verdict.

    Attributes
    ----------
    confidence : float in [0, 1]
    lost : bool
    per_view : dict camera name -> float confidence
    reason : str (empty when tracked)
    """

    confidence: float
    lost: bool
    per_view: dict
    reason: str = ""


class ResidualHistory:
    """The residual noise levels of each camera's recent well-tracked frames.

    Parameters
    ----------
    length : int
        Frames remembered per camera.
    """

    def __init__(self, length: int = 30):
        self._h: dict[str, deque] = {}
        self.length = int(length)

    def reference(self, camera: str) -> float:
        """Median noise level of the camera's remembered frames (NaN before any)."""
        h = self._h.get(camera)
        return float(np.median(h)) if h else float("nan")

    def add(self, camera: str, sigma: float) -> None:
        if math.isfinite(sigma):
            self._h.setdefault(camera, deque(maxlen=self.length)).append(float(sigma))


def view_confidence(st: ViewStats, sigma_ref: float) -> float:
    """One view's confidence in [0, 1] from its fit statistics and its camera's usual noise level."""
    if not (st.visible > 0 and math.isfinite(st.sigma) and math.isfinite(st.ncc)):
        return 0.0
    c_inl = float(np.clip((st.inliers - 0.4) / 0.4, 0.0, 1.0))
    c_ncc = float(np.clip((st.ncc - 0.5) / 0.4, 0.0, 1.0))
    c_vis = float(np.clip(st.visible / 0.4, 0.0, 1.0))
    c_sig = 1.0
    if math.isfinite(sigma_ref) and sigma_ref > 0:
        # the face's appearance drifts from what was learnt (a blink, a new light): only a residual
        # far above the usual says that what is fitted is no longer the face
        c_sig = float(np.clip(1.0 - (st.sigma / sigma_ref - 5.0) / 5.0, 0.0, 1.0))
    return c_inl * c_ncc * c_vis * c_sig


def assess(stats: Mapping[str, ViewStats], history: ResidualHistory) -> Assessment:
    """Confidence and lost/tracked verdict of a frame's fit.

    Parameters
    ----------
    stats : {camera: ViewStats}
    history : ResidualHistory

    Returns
    -------
    Assessment
    """
    per = {k: view_confidence(v, history.reference(k)) for k, v in stats.items()}
    conf = max(per.values()) if per else 0.0
    if conf >= LOST_CONFIDENCE:
        return Assessment(conf, False, per)
    worst = []
    for k, v in stats.items():
        bits = []
        if v.visible < 0.4:
            bits.append(f"{100 * v.visible:.0f}% of the face in view")
        if v.inliers < 0.6:
            bits.append(f"{100 * v.inliers:.0f}% of it as expected")
        ref = history.reference(k)
        if math.isfinite(ref) and v.sigma > 5.0 * ref:
            bits.append(f"residual {v.sigma / ref:.1f}x the usual")
        worst.append(f"{k}: " + (", ".join(bits) if bits else f"confidence {per[k]:.2f}"))
    return Assessment(conf, True, per, "; ".join(worst))
