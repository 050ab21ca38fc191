"""Overlay videos: each camera's frames with the tracked skeleton drawn on them.

Joints are projected with the camera's own lens model; left limbs are drawn in one colour, right
ones in another (so a left/right swap shows), the spine in white; an untracked frame says so.
Frames are written at most ``max_long_side`` pixels on their longer side.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from capture.frames import iter_frames
from capture.take import Take
from tracking.body.kinematics import motion_forward_kinematics
from tracking.body.motion import Motion
from tracking.body.skeleton import DEFAULT_JOINTS

__all__ = ["draw_skeleton", "write_overlays"]

_LEFT = (0, 200, 255)  # orange (BGR)
_RIGHT = (255, 160, 0)  # blue
_CENTRE = (255, 255, 255)


def _colour(name: str):
    return _LEFT if name.startswith("l_") else _RIGHT if name.startswith("r_") else _CENTRE


def draw_skeleton(image: np.ndarray, joints_px: np.ndarray, parents, names=DEFAULT_JOINTS, *, thickness: int = 2,
                  label: str | None = None) -> np.ndarray:
    """Draw bones between joints (in place) and return the image.

    Parameters
    ----------
    image : (H, W, 3) uint8 BGR
    joints_px : (J, 2) float, pixels in this image (NaN: not drawn)
    parents : sequence of int
    names : joint names (for the colours)
    label : text written in the top-left corner
    """
    h, w = image.shape[:2]
    for j, p in enumerate(parents):
        if p < 0:
            continue
        a, b = joints_px[p], joints_px[j]
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            continue
        if max(abs(a).max(), abs(b).max()) > 4 * max(h, w):
            continue
        cv2.line(image, tuple(np.round(a).astype(int)), tuple(np.round(b).astype(int)), _colour(names[j]), thickness,
                 cv2.LINE_AA)
    for j in range(len(parents)):
        q = joints_px[j]
        if np.all(np.isfinite(q)) and abs(q).max() < 4 * max(h, w):
            cv2.circle(image, tuple(np.round(q).astype(int)), thickness + 1, _colour(names[j]), -1, cv2.LINE_AA)
    if label:
        s = max(0.4, h / 900)
        cv2.putText(image, label, (8, int(22 * s + 6)), cv2.FONT_HERSHEY_SIMPLEX, s, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(image, label, (8, int(22 * s + 6)), cv2.FONT_HERSHEY_SIMPLEX, s, (255, 255, 255), 1, cv2.LINE_AA)
    return image


def write_overlays(folder, take: Take, cameras, motion: Motion, tracked: np.ndarray, first_frame: int, *,
                   max_long_side: int = 960, progress=None) -> list[Path]:
    """Write ``folder/<camera>_overlay.mp4`` for every camera.

    Parameters
    ----------
    folder : path
    take : Take
    cameras : sequence of Camera, full resolution (as the videos), in take camera order
    motion : Motion of the tracked frames (frame i is take frame ``first_frame + i``)
    tracked : (F,) bool
    first_frame : int
    max_long_side : int, pixels
    progress : callable(done, total), optional

    Returns
    -------
    list of Path, the videos written
    """
    from capture.video_writer import VideoWriter

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    joints, _ = motion_forward_kinematics(motion)
    F = motion.n_frames
    big = max(max(c.image_size) for c in cameras)
    scale = min(1.0, max_long_side / big)
    writers: dict[str, VideoWriter] = {}
    paths = []
    try:
        for t, imgs in iter_frames(take, start=first_frame, stop=first_frame + F, scale=scale):
            i = t - first_frame
            for cam, name in zip(cameras, take.cameras):
                img = np.ascontiguousarray(imgs[name])
                h, w = img.shape[:2]
                if name not in writers:
                    path = folder / f"{name}_overlay.mp4"
                    writers[name] = VideoWriter(path, take.fps, (w - w % 2, h - h % 2))
                    paths.append(path)
                sx, sy = w / cam.image_size[0], h / cam.image_size[1]
                if tracked[i]:
                    px = cam.project_world(joints[i])
                    px = (px + 0.5) * [sx, sy] - 0.5
                    draw_skeleton(img, px, motion.skeleton.parents, motion.skeleton.joint_names,
                                  thickness=max(1, round(h / 400)), label=f"{name} frame {t}")
                else:
                    draw_skeleton(img, np.full((motion.n_joints, 2), np.nan), motion.skeleton.parents,
                                  label=f"{name} frame {t}: not tracked")
                writers[name].write(img[: h - h % 2, : w - w % 2])
            if progress is not None:
                progress(i + 1, F)
    finally:
        for wr in writers.values():
            wr.close()
    return paths
