"""BVH reading and writing.

The forward kinematics of every real file is checked against an independent reference written
here: its own tokeniser and explicit per-joint 4x4 matrices built channel by channel in Python
loops (translation ``OFFSET + position channels``, then the rotation channels multiplied in file
order, i.e. intrinsic). Round trips are checked for exact skeletons and channel values.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capture.errors import FileFormatError, InputError
from retarget.bvh import read_bvh, read_bvh_raw, write_bvh
from tracking.body.kinematics import motion_forward_kinematics
from tracking.body.motion import Motion
from tracking.body.skeleton import Skeleton, default_skeleton

MOTION_FILES = ["cmu_iclone_002_01.bvh", "cmu_iclone_002_03.bvh", "cmu_iclone_002_04.bvh"]


# ---------------------------------------------------------------------------------------------
# independent reference


def _rot(axis: str, deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    if axis == "X":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "Y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def reference_fk(text: str) -> np.ndarray:
    """World positions (F, J, 3) in file units, joints (and end sites) in file order."""
    head, motion = text.split("MOTION")
    toks = head.split()
    joints = []  # [parent, offset, channels]
    stack = []
    k = 0
    while k < len(toks):
        t = toks[k]
        if t in ("ROOT", "JOINT"):
            joints.append([stack[-1] if stack else -1, None, []])
            k += 2
        elif t == "End":
            joints.append([stack[-1], None, []])
            k += 2
        elif t == "{":
            stack.append(len(joints) - 1)
            k += 1
        elif t == "}":
            stack.pop()
            k += 1
        elif t == "OFFSET":
            joints[stack[-1]][1] = [float(x) for x in toks[k + 1 : k + 4]]
            k += 4
        elif t == "CHANNELS":
            n = int(toks[k + 1])
            joints[stack[-1]][2] = toks[k + 2 : k + 2 + n]
            k += 2 + n
        else:
            k += 1
    rows = [list(map(float, ln.split())) for ln in motion.strip().splitlines()[2:] if ln.strip()]
    out = np.zeros((len(rows), len(joints), 3))
    for f, row in enumerate(rows):
        col = 0
        world = []
        for j, (parent, offset, chans) in enumerate(joints):
            t = np.array(offset, dtype=float)
            R = np.eye(3)
            for c in chans:
                v = row[col]
                col += 1
                if c.lower().endswith("position"):
                    t["XYZ".index(c[0].upper())] += v
                else:
                    R = R @ _rot(c[0].upper(), v)
            L = np.eye(4)
            L[:3, :3] = R
            L[:3, 3] = t
            W = L if parent < 0 else world[parent] @ L
            world.append(W)
            out[f, j] = W[:3, 3]
    return out


# ---------------------------------------------------------------------------------------------
# real files


@pytest.mark.realdata
@pytest.mark.parametrize("name", MOTION_FILES)
def test_real_file_fk_matches_independent_chain(data_real, name):
    path = data_real / "motion" / name
    m = read_bvh(path)
    assert m.fps == 60.0 and m.n_frames in (171, 86, 241)
    assert m.skeleton.joint_names[0] in ("RL_BoneRoot", "CC_Base_Hip")
    assert any(m.skeleton.end_sites) and m.skeleton.joint_names[m.skeleton.end_sites.index(True)].endswith("_end")
    pos, _ = motion_forward_kinematics(m)
    ref_cm = reference_fk(path.read_text())
    assert pos.shape == ref_cm.shape
    assert np.abs(pos - ref_cm / 100.0).max() < 1e-9  # metres
    # a figure of human size in metres (auto units chose centimetres)
    assert 1.2 < np.ptp(m.skeleton.rest_positions_m(), axis=0).max() < 2.0


@pytest.mark.realdata
@pytest.mark.parametrize("name", MOTION_FILES)
def test_real_file_round_trip(data_real, tmp_path, name):
    src = data_real / "motion" / name
    a = read_bvh(src)
    out1 = write_bvh(tmp_path / "one.bvh", a)
    b = read_bvh(out1)
    # the same skeleton (names, parents, end sites, channel layout, offsets bit for bit)
    assert b.skeleton == a.skeleton
    assert b.fps == a.fps and b.n_frames == a.n_frames
    assert np.abs(b.root_translation_m - a.root_translation_m).max() < 1e-15
    assert np.abs(np.abs(np.sum(b.rotations_xyzw * a.rotations_xyzw, -1)) - 1).max() < 1e-13
    assert np.abs(motion_forward_kinematics(b)[0] - motion_forward_kinematics(a)[0]).max() < 1e-12

    # channel values: the written file re-written gives the same numbers within 1e-9
    out2 = write_bvh(tmp_path / "two.bvh", b)
    r1, r2 = read_bvh_raw(out1), read_bvh_raw(out2)
    assert r1.channels == r2.channels and r1.joint_names == r2.joint_names
    assert np.abs(r2.values - r1.values).max() < 1e-9
    assert np.abs(r2.offsets - r1.offsets).max() < 1e-9

    # and equal the original file's values (angles modulo 360) wherever the original triple is
    # not at gimbal lock (middle angle +-90 degrees), where only the rotation is defined
    r0 = read_bvh_raw(src)
    assert r0.channels == r1.channels
    d = r1.values - r0.values
    rot_cols, gimbal = [], np.zeros_like(r0.values, dtype=bool)
    for j, ch in enumerate(r0.channels):
        cols = [r0.columns[j] + k for k, c in enumerate(ch) if c.endswith("rotation")]
        rot_cols += cols
        if len(cols) == 3:
            g = np.abs(np.abs(r0.values[:, cols[1]]) - 90.0) < 1e-6
            gimbal[:, cols] = g[:, None]
    d[:, rot_cols] = (d[:, rot_cols] + 180.0) % 360.0 - 180.0
    assert np.abs(d[~gimbal]).max() < 1e-9
    assert gimbal.sum() < 0.02 * gimbal.size


# ---------------------------------------------------------------------------------------------
# synthetic files: any channel order, position channels anywhere, end sites, units

SYNTH = """HIERARCHY
ROOT Hips
{
  OFFSET 1.0 90.0 -2.0
  CHANNELS 6 Zrotation Xposition Xrotation Zposition Yrotation Yposition
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    JOINT Head
    {
      OFFSET 0 50 5
      CHANNELS 3 Yrotation Xrotation Zrotation
      End Site
      {
        OFFSET 0 15 0
      }
    }
  }
  JOINT LeftLeg
  {
    OFFSET 10 -5 0
    CHANNELS 4 Yposition Zrotation Xrotation Yrotation
    JOINT LeftFoot
    {
      OFFSET 0 -80 0
      CHANNELS 1 Xrotation
      End Site
      {
        OFFSET 0 -5 12
      }
    }
  }
  JOINT RightLeg
  {
    OFFSET -10 -5 0
    CHANNELS 2 Zrotation Xrotation
    End Site
    {
      OFFSET 0 -85 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
"""


def _synth_rows(n=3, seed=0):
    """Motion lines for SYNTH: angles in the canonical ranges (middle of three within +-85 degrees,
    others within +-175) so that a written file must reproduce them exactly."""
    rng = np.random.default_rng(seed)
    big = lambda: rng.uniform(-175, 175)  # noqa: E731
    mid = lambda: rng.uniform(-85, 85)  # noqa: E731
    pos = lambda: rng.uniform(-30, 30)  # noqa: E731
    rows = []
    for _ in range(n):
        v = [big(), pos(), mid(), pos(), big(), pos()]  # Hips: Zrot Xpos Xrot Zpos Yrot Ypos
        v += [big(), mid(), big()]  # Spine XYZ
        v += [big(), mid(), big()]  # Head YXZ
        v += [pos(), big(), mid(), big()]  # LeftLeg: Ypos ZXY
        v += [big()]  # LeftFoot X
        v += [big(), mid()]  # RightLeg ZX
        rows.append(" ".join(f"{x:.6f}" for x in v))
    return "\n".join(rows) + "\n"


def _write(tmp_path, text, name="s.bvh"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_any_channel_order_and_positions(tmp_path):
    text = SYNTH + _synth_rows()
    p = _write(tmp_path, text)
    m = read_bvh(p)
    sk = m.skeleton
    assert sk.joint_names == ("Hips", "Spine", "Head", "Head_end", "LeftLeg", "LeftFoot", "LeftFoot_end", "RightLeg", "RightLeg_end")
    assert sk.end_sites == (False, False, False, True, False, False, True, False, True)
    assert sk.channel_orders == ("ZXY", "XYZ", "YXZ", "", "ZXY", "X", "", "ZX", "")
    assert m.fps == 30.0  # 0.0333333 is 1/30 to the printed digits
    other = read_bvh(_write(tmp_path, text.replace("Frame Time: 0.0333333", "Frame Time: 0.0334"), "o.bvh"))
    assert other.fps == 1 / 0.0334  # not an integer rate to the printed digits: kept as is
    assert m.joint_translations_m is not None  # LeftLeg has a position channel
    pos, _ = motion_forward_kinematics(m)
    assert np.abs(pos - reference_fk(text) / 100).max() < 1e-12
    # round trip: same skeleton and FK; the layout (including the odd orders) is kept; angles
    # in the canonical ranges come back exactly (unwrap=False: these random frames are no curve)
    m2 = read_bvh(write_bvh(tmp_path / "w.bvh", m, unwrap=False))
    assert m2.skeleton.same_structure(sk) and m2.skeleton.channels == sk.channels
    assert np.abs(motion_forward_kinematics(m2)[0] - pos).max() < 1e-13
    assert np.abs(read_bvh_raw(tmp_path / "w.bvh").values - read_bvh_raw(p).values).max() < 1e-9


def test_unwrap_keeps_curves_continuous(tmp_path):
    sk = Skeleton(("r", "r_end"), (-1, 0), [[0, 0, 0], [0, 1, 0]], end_sites=(False, True))
    deg = np.linspace(0, 400, 41)  # a steady turn through +-180 and past 360
    q = np.stack([Rotation.from_euler("ZYX", np.c_[10 + 0 * deg, deg * 0.2, deg], degrees=True).as_quat(), np.tile([0, 0, 0, 1.0], (41, 1))], 1)
    m = Motion(sk, 30, np.zeros((41, 3)), q)
    raw = read_bvh_raw(write_bvh(tmp_path / "u.bvh", m))
    assert np.abs(raw.values[:, 5] - deg).max() < 1e-9 and np.abs(raw.values[:, 3] - 10).max() < 1e-9
    wrapped = read_bvh_raw(write_bvh(tmp_path / "w.bvh", m, unwrap=False))
    assert np.abs(wrapped.values[:, 3:]).max() <= 180.0 and np.abs(wrapped.values[:, 5] - deg).max() > 300


def test_units(tmp_path):
    text = SYNTH + _synth_rows()
    cm = read_bvh(_write(tmp_path, text), units="cm")
    assert read_bvh(tmp_path / "s.bvh") == cm  # auto: a 1.6-unit-tall figure... is 160 here, so cm
    as_m = read_bvh(tmp_path / "s.bvh", units="m")
    assert np.allclose(as_m.skeleton.rest_offsets_m, cm.skeleton.rest_offsets_m * 100)
    # the same figure written in metres is detected as metres
    pm = write_bvh(tmp_path / "m.bvh", cm, units="m")
    back = read_bvh(pm)
    assert np.allclose(back.skeleton.rest_offsets_m, cm.skeleton.rest_offsets_m, atol=1e-15)
    assert np.allclose(motion_forward_kinematics(back)[0], motion_forward_kinematics(cm)[0], atol=1e-13)
    with pytest.raises(InputError):
        read_bvh(pm, units="furlong")
    with pytest.raises(InputError):
        write_bvh(tmp_path / "x.bvh", cm, units="km")


def test_write_motion_without_bvh_origin(tmp_path):
    sk = default_skeleton()
    F = 4
    q = Rotation.random(F * sk.n_joints, random_state=2).as_quat().reshape(F, sk.n_joints, 4)
    root = np.random.default_rng(3).normal(size=(F, 3))
    m = Motion(sk, 30.0, root, q)
    p = write_bvh(tmp_path / "d.bvh", m)
    text = p.read_text()
    assert "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation" in text
    assert "Frame Time: 0.03333333333333333" in text
    back = read_bvh(p)
    assert back.fps == 30.0
    # leaves got End Sites, read back as extra "<leaf>_end" joints; the 21 joints keep their order
    real = [j for j, e in enumerate(back.skeleton.end_sites) if not e]
    assert tuple(back.skeleton.joint_names[j] for j in real) == sk.joint_names
    assert [back.skeleton.joint_names[j] for j, e in enumerate(back.skeleton.end_sites) if e] == ["head_end", "l_wrist_end", "r_wrist_end", "l_toe_end", "r_toe_end"]
    pos0 = motion_forward_kinematics(m)[0]
    pos1 = motion_forward_kinematics(back)[0][:, real]
    assert np.abs(pos1 - pos0).max() < 1e-12
    assert np.abs(np.abs(np.sum(back.rotations_xyzw[:, real] * q, -1)) - 1).max() < 1e-13
    # animated translation on a joint without position channels gets them added
    jt = m.local_translations_m()
    jt[:, 14] += [0.0, 0.01, 0.0]
    back2 = read_bvh(write_bvh(tmp_path / "t.bvh", m.replace(joint_translations_m=jt)))
    assert back2.skeleton.channels[back2.skeleton.index("l_knee")][:3] == ("Xposition", "Yposition", "Zposition")
    assert np.abs(motion_forward_kinematics(back2)[0][:, real] - motion_forward_kinematics(m.replace(joint_translations_m=jt))[0]).max() < 1e-12
    # untracked frames cannot be written
    q2 = q.copy()
    q2[1] = np.nan
    with pytest.raises(InputError, match="untracked"):
        write_bvh(tmp_path / "n.bvh", m.replace(rotations_xyzw=q2))


def test_rotation_outside_partial_channels_gets_full_set(tmp_path):
    sk = Skeleton(("r", "a", "a_end"), (-1, 0, 1), [[0, 0, 0], [0, 1, 0], [0, 1, 0]], end_sites=(False, False, True),
                  channels=(("Xposition", "Yposition", "Zposition", "Yrotation"), ("Xrotation",), ()))  # fmt: skip
    q = np.tile([0, 0, 0, 1.0], (2, 3, 1))
    q[:, 0] = Rotation.from_euler("y", [[10], [20]], degrees=True).as_quat()  # representable with Y only
    q[:, 1] = Rotation.from_euler("xz", [[5, 0], [5, 30]], degrees=True).as_quat()  # needs Z too
    m = Motion(sk, 10, np.zeros((2, 3)), q)
    back = read_bvh(write_bvh(tmp_path / "p.bvh", m), units="m")
    assert back.skeleton.channels[0] == sk.channels[0]
    assert back.skeleton.channel_orders[1] == "XZY"
    assert np.abs(np.abs(np.sum(back.rotations_xyzw * q, -1)) - 1).max() < 1e-13


# ---------------------------------------------------------------------------------------------
# errors name the file and the line


def _lines(text):
    return text.splitlines()


@pytest.mark.parametrize(
    "mutate, line, match",
    [
        (lambda L: L.__setitem__(4, "  CHANNELS 6 Zrotation Xposition Xrotation"), 5, "says 6 channels but names 3"),
        (lambda L: L.__setitem__(4, "  CHANNELS six Zrotation"), 5, "bad CHANNELS line"),
        (lambda L: L.__setitem__(8, "    CHANNELS 3 Xrotation Wrotation Zrotation"), 9, "unknown channel 'Wrotation'"),
        (lambda L: L.__setitem__(8, "    CHANNELS 3 Xrotation Xrotation Zrotation"), 9, "repeats"),
        (lambda L: L.__setitem__(3, "  OFFSET 1.0 90.0"), 4, "OFFSET needs 3 numbers"),
        (lambda L: L.__setitem__(3, "  OFFSET 1.0 abc 3"), 4, "'abc' is not a number"),
        (lambda L: L.__setitem__(2, "  OFFSET 0 0 0"), 3, "expected '{'"),
        (lambda L: L.__setitem__(6, "    { {"), 7, "own line"),
        (lambda L: L.__setitem__(0, "HIERARCH"), 1, "HIERARCHY"),
        (lambda L: L.__setitem__(33, "  JOINT LeftLeg"), 34, "unique"),
        (lambda L: L.__setitem__(36, "    CHANNELS 2 Zrotation Xrotation Yrotation"), 37, "says 2 channels but names 3"),
        (lambda L: L.insert(43, "}"), 44, "MOTION"),
        (lambda L: L.__setitem__(44, "Frames 3"), 45, "Frames"),
        (lambda L: L.__setitem__(45, "Frame Time: -1"), 46, "positive"),
        (lambda L: L.__setitem__(46, L[46] + " 1.0"), 47, "expected 19 values (one per channel), found 20"),
        (lambda L: L.__setitem__(47, L[47].split(" ", 1)[1]), 48, "expected 19 values (one per channel), found 18"),
        (lambda L: L.__setitem__(48, L[48].replace(L[48].split()[3], "nope", 1)), 49, "value 4 'nope' is not a number"),
        (lambda L: L.insert(49, "1 2 3"), 50, "unexpected text"),
    ],
)
def test_bad_input_names_file_and_line(tmp_path, mutate, line, match):
    L = _lines(SYNTH + _synth_rows())
    mutate(L)
    p = _write(tmp_path, "\n".join(L) + "\n")
    with pytest.raises(FileFormatError) as ei:
        read_bvh(p)
    msg = str(ei.value)
    assert str(p) in msg and f"line {line}:" in msg, msg
    assert ei.value.line == line
    if match:
        assert match in msg


@pytest.mark.parametrize("cut_line", [3, 20, 43, 46, 48])
def test_truncated_file(tmp_path, cut_line):
    L = _lines(SYNTH + _synth_rows())
    text = "\n".join(L[:cut_line])
    if cut_line == 48:  # cut in the middle of the last motion line
        text += "\n" + L[48][: len(L[48]) // 2]
    p = _write(tmp_path, text)
    with pytest.raises(FileFormatError) as ei:
        read_bvh(p)
    msg = str(ei.value)
    assert str(p) in msg and "line " in msg
    assert "truncated" in msg, msg


def test_missing_file(tmp_path):
    with pytest.raises(FileFormatError, match="not found"):
        read_bvh(tmp_path / "none.bvh")


@pytest.mark.realdata
def test_real_file_through_body_json(data_real, tmp_path):
    """BVH -> body.json -> Motion is exact (channel layout and end sites carried along), and the
    Motion read back writes the same BVH text."""
    from tracking.body.bodyfile import read_body_json, write_body_json

    a = read_bvh(data_real / "motion" / MOTION_FILES[1])
    b = read_body_json(write_body_json(tmp_path / "body.json", a))
    assert b == a
    assert write_bvh(tmp_path / "a.bvh", a).read_text() == write_bvh(tmp_path / "b.bvh", b).read_text()
