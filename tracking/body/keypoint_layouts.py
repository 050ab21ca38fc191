"""2D keypoint layouts of body detectors (OpenPose BODY_25 and COCO-18, COCO-17) and where their
keypoints sit on this project's 21-joint default skeleton.

Each keypoint is a fixed point of the posed skeleton: a weighted sum of points attached to joints,
``p = sum_i w_i (p_world[j_i] + R_world[j_i] @ (s * o_i))``, with ``o_i`` an offset in joint
``j_i``'s frame for a 1.75 m person (the default skeleton's rest frames are the world's axes: Y up,
facing +Z, left +X) and ``s`` the skeleton's size relative to that (:func:`skeleton_scale`).

The mapping (BODY_25 index: name -> definition)::

     0 Nose       head + (0, -0.020, 0.115)      15/16 REye/LEye  head + (-/+0.032, 0.015, 0.085)
     1 Neck       mid(l_shoulder, r_shoulder)    17/18 REar/LEar  head + (-/+0.070, 0.010, 0.005)
     2/5 R/LShoulder  r_/l_shoulder              8 MidHip        mid(l_hip, r_hip)
     3/6 R/LElbow     r_/l_elbow                 9/12 R/LHip      r_/l_hip
     4/7 R/LWrist     r_/l_wrist                 10/13 R/LKnee    r_/l_knee
     11/14 R/LAnkle   r_/l_ankle                 21/24 L/RHeel    l_/r_ankle + (0, -0.050, -0.060)
     19/22 L/RBigToe  l_/r_toe + (-/+0.015, 0, 0.055)   20/23 L/RSmallToe  l_/r_toe + (+/-0.035, 0, 0.030)

BODY_25B (OpenPose's experimental model, Pose2Sim's default) has COCO-17's keypoints first, then
UpperNeck ``head + (0, -0.030, 0.030)``, HeadTop ``head + (0, 0.140, 0.020)`` and the same six foot
keypoints.

(``head`` is the joint at the base of the skull; ``toe`` the ball of the foot.) COCO-18 is BODY_25's
first 19 keypoints without MidHip, reordered as OpenPose's COCO model writes them; COCO-17 drops the
neck too. The synthetic takes' truth keypoints are made with exactly these definitions, so the
keypoint fit is unbiased on them. On a real detector's output they are biased where the detector's
keypoint is not the anatomical joint: COCO-style hips are annotated at the outside of the hip
(2-4 cm lateral and above the hip joint centre), shoulders at the top of the shoulder (acromion,
2-4 cm above and outside the glenohumeral centre), and OpenPose's Neck is the shoulders' midpoint,
the same definition as here. Such a bias is not estimated: a fixed offset per keypoint cannot be
told from the bone lengths from keypoints alone (hips marked 4 cm outside their joints fit as hips
8 cm wider apart; tried on a synthetic walk, 2026-12-22, the offsets came out under a quarter of
the truth and the hip scale took the rest). It shows in the fit's bone scales (BODY_25B on the
Pose2Sim demo: hips 1.19, shoulders 0.87 of the default's) and in its per-keypoint mean residual,
in the body frame, that :func:`tracking.body.fit_keypoints.fit_keypoints` reports
(``info["keypoint_bias_m"]``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.errors import InputError, ShapeError
from tracking.body.skeleton import Skeleton

__all__ = [
    "KeypointLayout",
    "LAYOUTS",
    "BODY_25",
    "COCO_18",
    "COCO_17",
    "BODY_25B",
    "layout_points",
    "skeleton_scale",
    "layout_terms",
]


@dataclass(frozen=True)
class KeypointLayout:
    """A detector's keypoints and their definitions on the default skeleton.

    Attributes
    ----------
    name : str
        ``"BODY_25"``, ``"COCO_18"`` or ``"COCO_17"``.
    names : tuple of str
        Keypoint names in the detector's order.
    terms : tuple of tuple of (joint name, weight, (x, y, z) offset in metres at 1.75 m)
        One tuple of terms per keypoint (weights sum to 1).
    """

    name: str
    names: tuple[str, ...]
    terms: tuple[tuple[tuple[str, float, tuple[float, float, float]], ...], ...]

    @property
    def n_keypoints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise InputError(f"{self.name} has no keypoint {name!r}; it has {', '.join(self.names)}") from None


_Z = (0.0, 0.0, 0.0)


def _j(joint: str):
    return ((joint, 1.0, _Z),)


def _mid(a: str, b: str):
    return ((a, 0.5, _Z), (b, 0.5, _Z))


def _off(joint: str, o):
    return ((joint, 1.0, tuple(float(v) for v in o)),)


_BODY_25 = (
    ("Nose", _off("head", (0.0, -0.020, 0.115))),
    ("Neck", _mid("l_shoulder", "r_shoulder")),
    ("RShoulder", _j("r_shoulder")),
    ("RElbow", _j("r_elbow")),
    ("RWrist", _j("r_wrist")),
    ("LShoulder", _j("l_shoulder")),
    ("LElbow", _j("l_elbow")),
    ("LWrist", _j("l_wrist")),
    ("MidHip", _mid("l_hip", "r_hip")),
    ("RHip", _j("r_hip")),
    ("RKnee", _j("r_knee")),
    ("RAnkle", _j("r_ankle")),
    ("LHip", _j("l_hip")),
    ("LKnee", _j("l_knee")),
    ("LAnkle", _j("l_ankle")),
    ("REye", _off("head", (-0.032, 0.015, 0.085))),
    ("LEye", _off("head", (0.032, 0.015, 0.085))),
    ("REar", _off("head", (-0.070, 0.010, 0.005))),
    ("LEar", _off("head", (0.070, 0.010, 0.005))),
    ("LBigToe", _off("l_toe", (-0.015, 0.0, 0.055))),
    ("LSmallToe", _off("l_toe", (0.035, 0.0, 0.030))),
    ("LHeel", _off("l_ankle", (0.0, -0.050, -0.060))),
    ("RBigToe", _off("r_toe", (0.015, 0.0, 0.055))),
    ("RSmallToe", _off("r_toe", (-0.035, 0.0, 0.030))),
    ("RHeel", _off("r_ankle", (0.0, -0.050, -0.060))),
)
_B25 = dict(_BODY_25)

BODY_25 = KeypointLayout("BODY_25", tuple(n for n, _ in _BODY_25), tuple(t for _, t in _BODY_25))
"""OpenPose's BODY_25 model (25 keypoints)."""

_COCO_18_NAMES = ("Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "RHip", "RKnee",
                  "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar")
COCO_18 = KeypointLayout("COCO_18", _COCO_18_NAMES, tuple(_B25[n] for n in _COCO_18_NAMES))
"""OpenPose's COCO model (18 keypoints: COCO-17 plus the neck, in OpenPose's order)."""

_COCO_17 = (("nose", "Nose"), ("left_eye", "LEye"), ("right_eye", "REye"), ("left_ear", "LEar"), ("right_ear", "REar"),
            ("left_shoulder", "LShoulder"), ("right_shoulder", "RShoulder"), ("left_elbow", "LElbow"),
            ("right_elbow", "RElbow"), ("left_wrist", "LWrist"), ("right_wrist", "RWrist"), ("left_hip", "LHip"),
            ("right_hip", "RHip"), ("left_knee", "LKnee"), ("right_knee", "RKnee"), ("left_ankle", "LAnkle"),
            ("right_ankle", "RAnkle"))
COCO_17 = KeypointLayout("COCO_17", tuple(n for n, _ in _COCO_17), tuple(_B25[b] for _, b in _COCO_17))
"""The COCO person keypoints (17, as in COCO annotations and results)."""

_BODY_25B = tuple(_COCO_17[i][1] for i in range(17)) + ("UpperNeck", "HeadTop", "LBigToe", "LSmallToe", "LHeel",
                                                        "RBigToe", "RSmallToe", "RHeel")
_B25B_EXTRA = {
    "UpperNeck": _off("head", (0.0, -0.030, 0.030)),  # MPII's "upper neck": the top of the neck, under the chin
    "HeadTop": _off("head", (0.0, 0.140, 0.020)),  # the vertex
}
BODY_25B = KeypointLayout("BODY_25B", _BODY_25B,
                          tuple(_B25B_EXTRA.get(n, _B25.get(n)) for n in _BODY_25B))
"""OpenPose's experimental BODY_25B model (25 keypoints: COCO-17's, upper neck, head top, six on the feet),
the model Pose2Sim uses; as many keypoints as BODY_25 in another order."""

LAYOUTS: dict[str, KeypointLayout] = {lay.name: lay for lay in (BODY_25, BODY_25B, COCO_18, COCO_17)}
"""Layouts by name."""

_LEG_175 = 0.83  # hip -> knee -> ankle of the default skeleton at 1.75 m


def skeleton_scale(skeleton: Skeleton) -> float:
    """The skeleton's size relative to the 1.75 m default: its left leg (hip-knee-ankle) / 0.83 m."""
    P = skeleton.rest_positions_m()
    i = [skeleton.index(n) for n in ("l_hip", "l_knee", "l_ankle")]
    return float((np.linalg.norm(P[i[1]] - P[i[0]]) + np.linalg.norm(P[i[2]] - P[i[1]])) / _LEG_175)


def layout_terms(layout: KeypointLayout, skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The layout's definitions as arrays on ``skeleton``, offsets scaled to its size.

    Returns
    -------
    joints : (K, 2) int64, joint indices (a one-joint keypoint repeats its joint)
    weights : (K, 2) float64, summing to 1 per keypoint (0 for a repeated term)
    offsets_m : (K, 2, 3) float64, metres, in each joint's frame
    """
    K = layout.n_keypoints
    joints = np.zeros((K, 2), np.int64)
    weights = np.zeros((K, 2))
    offsets = np.zeros((K, 2, 3))
    s = skeleton_scale(skeleton)
    for k, terms in enumerate(layout.terms):
        for i, (name, w, o) in enumerate(terms):
            joints[k, i] = skeleton.index(name)
            weights[k, i] = w
            offsets[k, i] = np.asarray(o) * s
        if len(terms) == 1:
            joints[k, 1] = joints[k, 0]
    return joints, weights, offsets


def layout_points(layout: KeypointLayout, skeleton: Skeleton, T_world_joint) -> np.ndarray:
    """World positions of the layout's keypoints on a posed skeleton.

    Parameters
    ----------
    layout : KeypointLayout
    skeleton : Skeleton
        With the default skeleton's joint names.
    T_world_joint : (..., J, 4, 4) float64
        Joint-to-world transforms (:func:`tracking.body.kinematics.global_transforms`), metres.

    Returns
    -------
    points_world : (..., K, 3) float64, metres, world (NaN where the pose is NaN)
    """
    T = np.asarray(T_world_joint, dtype=np.float64)
    if T.ndim < 3 or T.shape[-3:] != (skeleton.n_joints, 4, 4):
        raise ShapeError(f"layout_points: T_world_joint must be (..., {skeleton.n_joints}, 4, 4), got {T.shape}")
    joints, weights, offsets = layout_terms(layout, skeleton)
    Tj = T[..., joints, :, :]  # (..., K, 2, 4, 4)
    p = Tj[..., :3, 3] + np.einsum("...ij,...j->...i", Tj[..., :3, :3], offsets)
    return np.sum(p * weights[..., None], axis=-2)
