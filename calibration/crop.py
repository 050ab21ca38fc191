"""Cameras whose videos are not the size they were calibrated at.

A camera model holds for the image it was calibrated on. A video that was cropped afterwards
(a few columns or rows cut off, e.g. to make its width a multiple an encoder wants) is seen by
the same lens with the principal point moved by the crop's offset. :func:`cropped_camera` makes
that camera; :func:`camera_for_video` decides, for a video of a given size, whether it is the
calibrated image, a crop it recognises, or neither (an error: tracking against a wrong
principal point silently shifts every ray).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from calibration.camera import Camera
from capture.errors import CameraError

__all__ = ["cropped_camera", "camera_for_video", "MAX_CROP_PX"]

#: Largest difference (pixels, per axis) between a video and its calibration that is taken for a crop.
MAX_CROP_PX = 16


def cropped_camera(camera: Camera, left: int, top: int, width: int, height: int) -> Camera:
    """The camera seeing the ``width`` x ``height`` window of its image whose top-left pixel is ``(left, top)``.

    Parameters
    ----------
    camera : Camera
    left, top : int, pixels cut from the left and the top
    width, height : int, the cropped image's size

    Returns
    -------
    Camera (same lens and pose, principal point moved, new image size)
    """
    k = np.array(camera.intrinsics, dtype=np.float64)
    k[2] -= float(left)
    k[3] -= float(top)
    info = dict(camera.info)
    info["crop"] = {"left": int(left), "top": int(top), "width": int(width), "height": int(height),
                    "calibrated_size": list(camera.image_size)}
    return replace(camera, image_size=(int(width), int(height)), intrinsics=k, info=info)


def camera_for_video(camera: Camera, video_size: tuple[int, int]) -> tuple[Camera, str | None]:
    """The camera for a video of ``video_size`` = (w, h).

    The same size: the camera itself. A video smaller by an even number of pixels, at most
    :data:`MAX_CROP_PX`, along one or both axes: a centred crop (as ``ffmpeg -vf crop=W:H`` makes by
    default: half the difference cut from each side), with a note saying so. Anything else is refused.

    Returns
    -------
    camera : Camera
    note : str or None (what was assumed, for the user)

    Raises
    ------
    CameraError
        Naming the camera, both sizes and what to do.
    """
    cw, ch = camera.image_size
    vw, vh = int(video_size[0]), int(video_size[1])
    if (vw, vh) == (cw, ch):
        return camera, None
    dw, dh = cw - vw, ch - vh
    if 0 <= dw <= MAX_CROP_PX and 0 <= dh <= MAX_CROP_PX and dw % 2 == 0 and dh % 2 == 0:
        cam = cropped_camera(camera, dw // 2, dh // 2, vw, vh)
        return cam, (f"camera '{camera.name}': video {vw}x{vh} is {dw} x {dh} px smaller than its calibration "
                     f"{cw}x{ch}; taken as a centred crop ({dw // 2} px off each side, {dh // 2} top and bottom)")
    raise CameraError(
        f"camera '{camera.name}': video frames are {vw}x{vh} but the rig calibrated it at {cw}x{ch}; only a "
        f"centred crop of up to {MAX_CROP_PX} px is taken as the same camera. Calibrate the camera at the video's "
        "size (or give the rig that belongs to these videos)"
    )
