"""A first head pose from the face detector: box -> eyes and mouth -> Candide pose.

The eigenface detector's box is the window of a face crop aligned like scikit-image's
``lfw_subset`` faces, whose eye centres and mouth centre sit at fixed places in the crop
(``CROP_LANDMARKS``), so a box gives the three landmarks (:func:`box_landmarks`); the eye
centres are then refined on the image's gradients (:func:`~tracking.face.tracker.eyes.eye_centre`).
The model's matching points are the pupils (means of the iris vertices) and the mouth centre
(the mean of the lip mid-points 7 and 8), as the detector's training crops were aligned.

One camera (:func:`pose_from_landmarks`): the face is taken to look at the camera, rolled as its
eye line, at the depth where the model's pupils are as far apart as the image's (the metric
convention of :func:`tracking.face.candide.metric_scale` makes that a depth in metres). Several
calibrated cameras (:func:`pose_from_views`): the landmarks seen in two or more are triangulated
and the model's three points aligned to them (Kabsch), which also measures the face's size.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from calibration.camera import Camera
from capture.errors import InputError
from tracking.face.detection.crops import CROP_LANDMARKS  # the detector's crop convention
from tracking.face.tracker.eyes import eye_centre
from tracking.face.tracker.geometry import HeadPose
from tracking.face.tracker.landmarks import line_ends, line_extent, line_response
from tracking.face.tracker.shaped import ShapedFace, shaped_face

__all__ = ["box_landmarks", "refine_eyes", "model_landmarks", "pose_from_landmarks", "pose_from_views", "find_corners",
           "refine_by_corners", "PUPIL_LEFT", "PUPIL_RIGHT", "MOUTH_CENTRE", "CORNER_SHAPE_UNITS"]

#: Candide vertices whose mean is the subject's left pupil / right pupil / mouth centre.
PUPIL_LEFT: tuple[int, ...] = (67, 68, 71, 72)
PUPIL_RIGHT: tuple[int, ...] = (69, 70, 73, 74)
MOUTH_CENTRE: tuple[int, ...] = (7, 8)
_CROP = 25.0


def box_landmarks(box) -> np.ndarray:
    """Image-left eye, image-right eye and mouth centre implied by a detection box.

    Parameters
    ----------
    box : (x, y, w, h) pixels, the detector's box (OpenCV ``Rect`` convention)

    Returns
    -------
    (3, 2) float64, pixels (pixel-centre coordinates)
    """
    x, y, w, h = (float(v) for v in box)
    c = np.array([x + w / 2 - 0.5, y + h / 2 - 0.5])
    return c + (np.asarray(CROP_LANDMARKS, dtype=np.float64) - (_CROP - 1) / 2) * np.array([w, h]) / _CROP


def refine_eyes(grey: np.ndarray, landmarks: np.ndarray, box_width: float, *, max_shift: float = 0.08) -> np.ndarray:
    """Move the two eye landmarks onto the iris centres found nearby.

    Parameters
    ----------
    grey : (H, W) float32 grey image
    landmarks : (3, 2) float64, pixels (eyes, mouth)
    box_width : float, pixels (the detection box's width: sets the search region)
    max_shift : float
        An eye moves at most this fraction of the box width (a centre found further off is
        taken for a mistake: glasses, hair, a closed eye).

    Returns
    -------
    (3, 2) float64, pixels
    """
    out = np.array(landmarks, dtype=np.float64)
    r = 0.15 * box_width
    for i in range(2):
        e = out[i]
        c, strength = eye_centre(grey, (e[0] - r, e[1] - 0.7 * r, e[0] + r, e[1] + 0.7 * r))
        if np.all(np.isfinite(c)) and np.linalg.norm(c - e) <= max_shift * box_width and strength > 0.05:
            out[i] = c
    return out


def model_landmarks(face: ShapedFace, au=None) -> np.ndarray:
    """The model's subject-left pupil, subject-right pupil and mouth centre, (3, 2... 3) model units."""
    v = face.vertices(au)
    return np.stack([v[list(PUPIL_LEFT)].mean(0), v[list(PUPIL_RIGHT)].mean(0), v[list(MOUTH_CENTRE)].mean(0)])


def pose_from_landmarks(landmarks: np.ndarray, camera: Camera, face: ShapedFace, up_world=None,
                        facing_world=None) -> HeadPose:
    """A head pose (world frame) that puts the model's pupils and mouth on three landmarks.

    Three landmarks cannot tell how the face is turned; it is taken to look at the camera, or,
    with ``up_world``, to be upright and to look level (its forward axis perpendicular to up)
    towards the camera, which is how a person standing or sitting in front of a camera usually
    holds the head. Either way it is rolled as its eye line, at the depth where the model's pupils
    are as far apart as the image's.

    Parameters
    ----------
    landmarks : (3, 2) float64, pixels: image-left eye, image-right eye, mouth centre
    camera : Camera
    face : ShapedFace (its scale sets the depth)
    up_world : (3,) float64, optional
        The world's up direction.
    facing_world : (3,) float64, metres, optional
        With ``up_world``: the point the face looks towards (default the camera's centre; several
        cameras in front of a person: the middle of them).

    Returns
    -------
    HeadPose, world frame
    """
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.shape != (3, 2) or not np.all(np.isfinite(lm)):
        raise InputError(f"pose_from_landmarks: expected finite (3, 2) landmarks, got {lm.shape}")
    el, er = lm[0], lm[1]
    th = np.arctan2(er[1] - el[1], er[0] - el[0])
    c, s = np.cos(th), np.sin(th)
    # model +x (subject's left) -> image right, +y (up) -> image up, +z (out of the face) -> towards the camera
    R_cam_model = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])
    pts = model_landmarks(face) * face.scale
    d_m = float(np.linalg.norm(pts[0] - pts[1]))
    rays = camera.unproject(lm)
    rays = rays / rays[:, 2:3]
    d_n = float(np.linalg.norm(rays[0] - rays[1]))  # in normalised coordinates, distortion removed
    if not d_n > 0:
        raise InputError("pose_from_landmarks: the two eye landmarks coincide")
    Z = d_m / d_n
    Rcw = camera.R_cam_world
    if up_world is not None:
        up_c = Rcw @ np.asarray(up_world, dtype=np.float64)
        up_c = up_c / np.linalg.norm(up_c)
        ray = rays.mean(axis=0)
        to = -ray
        if facing_world is not None:  # from the face (at depth Z along the ray) to the point
            to = camera.to_camera(np.asarray(facing_world, dtype=np.float64)[None])[0] - Z * ray / np.linalg.norm(ray) * np.linalg.norm(ray)
        fwd = to - (to @ up_c) * up_c  # level, towards the camera (or the point)
        if np.linalg.norm(fwd) > 1e-6:
            fwd /= np.linalg.norm(fwd)
            x = np.cross(up_c, fwd)
            level = np.stack([x, up_c, fwd], axis=1)  # columns: model x, y, z in the camera frame
            # roll about the forward axis until the model's x axis runs along the eye line in the image
            phis = np.radians(np.linspace(-60.0, 60.0, 241))
            ax = np.cos(phis)[:, None] * x[None] + np.sin(phis)[:, None] * up_c[None]
            err = np.angle(np.exp(1j * (np.arctan2(ax[:, 1], ax[:, 0]) - th)))
            phi = phis[int(np.argmin(np.abs(err)))]
            c, s_ = np.cos(phi), np.sin(phi)
            R_cam_model = level @ np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    t_cam = Z * rays.mean(axis=0) - R_cam_model @ pts.mean(axis=0)
    return HeadPose(Rcw.T @ R_cam_model, Rcw.T @ (t_cam - camera.rt_cam_world[3:]))


def _triangulate(rays_world: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Least-squares point closest to rays (origin, unit direction)."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for o, d in rays_world:
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ o
    return np.linalg.solve(A, b)


def pose_from_views(landmarks: Mapping[str, np.ndarray], cameras: Mapping[str, Camera],
                    face: ShapedFace, up_world=None) -> tuple[HeadPose, float | None]:
    """Head pose from the landmarks of several calibrated cameras.

    The rotation is the one :func:`pose_from_landmarks` gives in the camera that sees the eyes
    furthest apart (the one the face is turned to most), looking towards the middle of the cameras
    that see the face when ``up_world`` is given; with two or more cameras the two eye
    centres are triangulated, which places the face in depth and measures its size, and the
    pose is moved so that the model's pupils' midpoint lands on theirs. (The three landmarks are too
    few and too noisy to triangulate a rotation from.)

    Parameters
    ----------
    landmarks : {camera name: (3, 2) float64 pixels}
        Per camera, image-left eye, image-right eye, mouth centre.
    cameras : {camera name: Camera}
    face : ShapedFace
    up_world : (3,) float64, optional
        As :func:`pose_from_landmarks`.

    Returns
    -------
    pose : HeadPose, world frame
    scale : float or None
        Metres per model unit measured from the triangulated eyes (None with one camera).
    """
    names = [n for n in landmarks if n in cameras]
    if not names:
        raise InputError("pose_from_views: no landmarks in a known camera")
    spread = {n: float(np.linalg.norm(np.subtract(landmarks[n][1], landmarks[n][0]))) for n in names}
    best = max(names, key=lambda n: spread[n])
    middle = np.mean([cameras[n].center_world for n in names], axis=0)
    pose = pose_from_landmarks(landmarks[best], cameras[best], face, up_world, middle if len(names) > 1 else None)
    if len(names) == 1:
        return pose, None
    if up_world is not None:
        # every camera's eye line says how the face is rolled: their mean rotation (chordal)
        Rs = [pose_from_landmarks(landmarks[n], cameras[n], face, up_world, middle).R for n in names]
        U, _, Vt = np.linalg.svd(np.sum(Rs, axis=0))
        pose = HeadPose(U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt, pose.t)
    eyes = np.zeros((2, 3))
    for k in range(2):  # image-left eye and image-right eye: the same eye in every camera facing the face
        rays = []
        for n in names:
            o, d = cameras[n].rays_world(np.asarray(landmarks[n], dtype=np.float64)[k][None])
            rays.append((o, d[0]))
        eyes[k] = _triangulate(rays)
    P = model_landmarks(face)
    s = float(np.linalg.norm(eyes[0] - eyes[1]) / np.linalg.norm(P[0] - P[1]))
    mid_model = 0.5 * (P[0] + P[1])
    t = eyes.mean(axis=0) - pose.R @ (s * mid_model)
    return HeadPose(pose.R, t), s


#: Shape units :func:`refine_by_corners` adjusts (the eyes' and mouth's proportions).
CORNER_SHAPE_UNITS: tuple[str, ...] = ("eyes_width", "eye_separation_distance", "eyes_vertical_position",
                                       "mouth_width", "mouth_vertical_position")


def find_corners(grey: np.ndarray, landmarks: np.ndarray, mouth_px: np.ndarray) -> dict[int, np.ndarray]:
    """Eye and mouth corners near a first fit, as Candide vertex -> image point.

    Parameters
    ----------
    grey : (H, W) float32 grey image
    landmarks : (3, 2) float64, pixels: image-left eye centre, image-right eye centre, mouth centre
    mouth_px : (2,) float64, pixels: the model's mouth centre in the first fit

    Returns
    -------
    dict: some of 53, 56 (the subject's right eye: outer, inner corner), 23, 20 (left eye: inner,
    outer), 64, 31 (mouth: right, left corner); an eye or the mouth is left out when its line's
    ends are not where a face's could be (too narrow or wide, too far from the eye centre, the
    mouth lopsided about the eyes' midline)
    """
    el, er = np.asarray(landmarks[0], dtype=np.float64), np.asarray(landmarks[1], dtype=np.float64)
    d = float(np.linalg.norm(er - el))
    out: dict[int, np.ndarray] = {}
    if not d > 8:
        return out
    resp = line_response(grey, 0.03 * d)
    for centre, (left_v, right_v) in ((el, (53, 56)), (er, (23, 20))):
        ends = line_extent(resp, (centre[0] - 0.45 * d, centre[1] - 0.12 * d, centre[0] + 0.45 * d, centre[1] + 0.12 * d))
        if ends is None:
            continue
        a, b = ends
        width = b[0] - a[0]
        if 0.35 * d <= width <= 0.75 * d and a[0] < centre[0] < b[0] and max(abs(a[1] - centre[1]), abs(b[1] - centre[1])) < 0.1 * d:
            out[left_v], out[right_v] = a, b
    m = np.asarray(mouth_px, dtype=np.float64)
    ends = line_ends(resp, (m[0] - 0.6 * d, m[1] - 0.15 * d, m[0] + 0.6 * d, m[1] + 0.15 * d), level=0.5)
    if ends is not None:
        a, b = ends
        mid = 0.5 * (el[0] + er[0])
        if 0.5 * d <= b[0] - a[0] <= 1.3 * d and abs((mid - a[0]) - (b[0] - mid)) < 0.1 * d:
            out[64], out[31] = a, b
    return out


def refine_by_corners(grey: np.ndarray, camera: Camera, face: ShapedFace, pose: HeadPose, landmarks: np.ndarray, *,
                      shape_sd: float = 0.5, rot_sd_deg: float = 8.0, iterations: int = 6) -> tuple[HeadPose, ShapedFace]:
    """Fit the first pose and the eyes' and mouth's proportions to the corners found in the image.

    The pupils go on the eye centres found, the mouth centre loosely on the detector's, and the eye
    and mouth corners (:func:`find_corners`) on theirs: Gauss-Newton on the reprojection errors,
    over the position, a roll about the line of sight and :data:`CORNER_SHAPE_UNITS`, with Gaussian
    priors (the shape units around the face's, the roll around the first guess). The scale stays while fitting and is then reset to the
    metric convention (:func:`tracking.face.candide.metric_scale`) for the new shape, the face
    moved along the line of sight so that it keeps its size in the image.

    Parameters
    ----------
    grey : (H, W) float32 grey image
    camera : Camera
    face : ShapedFace
    pose : HeadPose, world frame (the first guess)
    landmarks : (3, 2) float64, pixels: image-left eye, image-right eye, mouth centre (the eyes refined)

    Returns
    -------
    pose : HeadPose, face : ShapedFace (the same when no corner is found)
    """
    from tracking.face.tracker.projection import camera_arrays, project_points, project_samples

    cam = camera_arrays(camera)
    model = face.model
    V0 = face.vertices()
    mouth_px = project_points(cam, pose, face.scale, V0[list(MOUTH_CENTRE)].mean(axis=0)[None])[0][0]
    corners = find_corners(grey, landmarks, mouth_px)
    if not corners:
        return pose, face
    su_idx = [model.su_index(k) for k in CORNER_SHAPE_UNITS]
    # the points: both pupils (means of the iris vertices), then the corners found
    # the pupils, the mouth centre the detector implies (loosely: the box does not place it well), the corners
    W = [np.bincount(list(PUPIL_RIGHT), minlength=model.n_vertices) / 4.0,
         np.bincount(list(PUPIL_LEFT), minlength=model.n_vertices) / 4.0,
         np.bincount(list(MOUTH_CENTRE), minlength=model.n_vertices) / 2.0]
    targets = [np.asarray(landmarks[k], dtype=np.float64) for k in range(3)]
    for v, p in corners.items():
        w = np.zeros(model.n_vertices)
        w[v] = 1.0
        W.append(w)
        targets.append(p)
    W = np.stack(W)
    T = np.stack(targets)
    dirs = np.einsum("mv,kvj->kmj", W, model.su_deltas[su_idx])
    d_px = float(np.linalg.norm(T[1] - T[0]))
    sd_px = np.full(len(T), max(0.5, 0.015 * d_px))
    sd_px[2] *= 6.0
    sd_px = np.repeat(sd_px, 2)
    dsig = np.zeros(len(su_idx))
    st = pose
    # only a roll about the line of sight: corners in one image cannot tell a turn or a nod of the
    # head from the face's proportions, and the first guess (level, towards the camera) is kept
    sight = st.t - camera.center_world
    sight /= np.linalg.norm(sight)
    for _ in range(iterations):
        V = V0 + np.tensordot(dsig, model.su_deltas[su_idx], axes=(0, 0))
        pr = project_samples(cam, st, face.scale, W @ V, dirs)
        r = (pr.px - T).ravel() / sd_px
        J6 = pr.J.reshape(-1, pr.J.shape[2]) / sd_px[:, None]
        J = np.concatenate([J6[:, :3] @ sight[:, None], J6[:, 3:]], axis=1)
        n = J.shape[1]
        P = np.zeros(n)
        P[0] = 1.0 / np.radians(rot_sd_deg) ** 2
        P[1:4] = 1.0 / 0.02**2
        P[4:] = 1.0 / shape_sd**2
        g = J.T @ r + np.r_[np.zeros(4), dsig * P[4:]]
        delta = -np.linalg.solve(J.T @ J + np.diag(P), g)
        st = st.updated(delta[0] * sight, delta[1:4])
        dsig = dsig + delta[4:]
    sigma = np.array(face.sigma, dtype=np.float64)
    sigma[su_idx] += dsig
    new = shaped_face(model, sigma, face.eye_corner_distance_m, au_keys=face.au_keys)
    # keep the image size: scale the model origin's distance from the camera by the scale's change
    c = camera.center_world
    t = c + (st.t - c) * (new.scale / face.scale)
    return HeadPose(st.R, t), new
