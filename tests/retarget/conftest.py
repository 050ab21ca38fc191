"""Fixtures for the retarget tests: the Khronos glTF-Validator and three.js's GLTFLoader run with
Node (``node_modules`` from ``npm ci``, see package.json), a small default-skeleton walk, and the
glTF characters."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
_VALIDATE_JS = r"""
const v = require('gltf-validator');
const fs = require('fs');
const f = process.argv[1];
v.validateBytes(new Uint8Array(fs.readFileSync(f)), {maxIssues: 0, writeTimestamp: false, uri: f})
  .then((r) => process.stdout.write(JSON.stringify(r)))
  .catch((e) => { process.stderr.write(String(e)); process.exit(1); });
"""


@pytest.fixture(scope="session")
def node_exe(skip_or_fail) -> str:
    """The Node.js executable, with the validator and three.js installed (skipped if not; fails in CI)."""
    node = shutil.which("node")
    if node is None:
        skip_or_fail("Node.js not found: the glTF checks run the Khronos validator and three.js with Node (make validator)")
    for pkg in ("gltf-validator", "three"):
        if not (REPO / "node_modules" / pkg).is_dir():
            skip_or_fail(f"node_modules/{pkg} missing: run `npm ci` (make validator) in {REPO}")
    return node


@pytest.fixture(scope="session")
def gltf_validate(node_exe):
    """``gltf_validate(path) -> report dict`` from the Khronos glTF-Validator (every issue listed)."""
    node = node_exe

    def run(path) -> dict:
        p = subprocess.run([node, "-e", _VALIDATE_JS, str(Path(path).resolve())], cwd=REPO, capture_output=True,
                           text=True, timeout=120)
        assert p.returncode == 0, f"validator failed on {path}: {p.stderr}"
        return json.loads(p.stdout)

    return run


@pytest.fixture(scope="session")
def assert_valid(gltf_validate):
    """``assert_valid(path, allowed=())``: 0 errors and 0 warnings except the codes in ``allowed``."""

    def check(path, allowed=()):
        rep = gltf_validate(path)
        bad = [m for m in rep["issues"]["messages"] if m["severity"] <= 1 and m["code"] not in allowed]
        assert not bad, f"{path}: validator errors/warnings {json.dumps(bad, indent=1)}"
        return rep

    return check


@pytest.fixture(scope="session")
def three_load(node_exe):
    """``three_load(path, times=()) -> dict``: three.js GLTFLoader + AnimationMixer in Node
    (tests/retarget/three_load.mjs): clips, tracks, bone names, morph dictionaries and, at each
    time, bone world positions and morph influences."""
    node = node_exe
    script = Path(__file__).with_name("three_load.mjs")

    def run(path, times=()) -> dict:
        p = subprocess.run([node, str(script), str(Path(path).resolve()), *[repr(float(t)) for t in times]], cwd=REPO,
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, f"three.js could not load {path}: {p.stderr[-2000:]}"
        return json.loads(p.stdout)

    return run


@pytest.fixture(scope="session")
def characters(data_real, skip_or_fail) -> Path:
    d = data_real / "characters"
    if not (d / "CesiumMan.glb").is_file():
        skip_or_fail(f"no characters in {d}")
    return d


@pytest.fixture(scope="session")
def cmu_walk(data_real, skip_or_fail):
    from retarget.bvh import read_bvh

    p = data_real / "motion" / "cmu_iclone_002_01.bvh"
    if not p.is_file():
        skip_or_fail(f"{p} missing")
    return read_bvh(p)


def walk_motion(n_frames: int = 120, fps: float = 60.0, skeleton=None, seed: int = 0):
    """A procedural walk on the default skeleton: hips swing, knees bend in swing, arms swing,
    the root moves forward and bobs; a little noise. Feet are not planted exactly."""
    from tracking.body import quaternion as qn
    from tracking.body.motion import Motion
    from tracking.body.skeleton import default_skeleton

    sk = default_skeleton() if skeleton is None else skeleton
    t = np.arange(n_frames) / fps
    w = 2 * np.pi * 1.0
    ang = np.zeros((n_frames, sk.n_joints, 3))
    ang[:, 0, 1] = 0.05 * np.sin(w * t)
    ang[:, 13, 0], ang[:, 17, 0] = -0.4 * np.sin(w * t), 0.4 * np.sin(w * t)
    ang[:, 14, 0] = 0.7 * np.clip(np.sin(w * t + 1.0), 0, None)
    ang[:, 18, 0] = 0.7 * np.clip(-np.sin(w * t + 1.0), 0, None)
    ang[:, 6, 2], ang[:, 10, 2] = -1.2 + 0.1 * np.sin(w * t), 1.2 + 0.1 * np.sin(w * t)
    ang[:, 7, 1], ang[:, 11, 1] = 0.3 + 0.2 * np.sin(w * t), -0.3 - 0.2 * np.sin(w * t)
    ang += np.random.default_rng(seed).normal(0, 0.002, ang.shape)
    root = np.stack([0.01 * np.sin(w * t), 0.93 + 0.015 * np.cos(2 * w * t), 1.1 * t], axis=1)
    return Motion(sk, fps, root, qn.quat_from_euler(ang, "XYZ"))


@pytest.fixture(scope="session")
def walk():
    return walk_motion()


@pytest.fixture(scope="session")
def bare_default_character():
    """The default skeleton as a glTF character with one small skinned box per bone (no markerless import)."""
    from retarget.gltf_write import build_character
    from tracking.body.skeleton import default_skeleton

    return build_character(default_skeleton(), [_bone_boxes(default_skeleton())], name="boxes")


def _bone_boxes(sk):
    from retarget.character import MeshData

    P = sk.rest_positions_m()
    verts, faces, joints = [], [], []
    cube = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * 0.02
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    for j in range(sk.n_joints):
        base = len(verts)
        verts.extend(P[j] + cube)
        joints.extend([j] * 8)
        for a, b, c, d in quads:
            faces += [(base + a, base + b, base + c), (base + a, base + c, base + d)]
    V = len(verts)
    jj = np.zeros((V, 4), int)
    jj[:, 0] = joints
    ww = np.zeros((V, 4))
    ww[:, 0] = 1
    return MeshData("boxes", np.array(verts), np.array(faces), jj, ww)


@pytest.fixture(scope="session")
def make_walk():
    """``make_walk(n_frames=120, fps=60, skeleton=None, seed=0) -> Motion`` (see walk_motion)."""
    return walk_motion


def _own_world_positions(path, times, animation=0):
    """Independent forward kinematics of a .glb: pygltflib + scipy only (no retarget code).

    Samples every TRS channel of one animation at ``times`` (LINEAR: lerp, slerp for rotations;
    STEP; CUBICSPLINE Hermite) and composes node matrices down the scene tree.
    Returns {node name: (T, 3) world positions}.
    """
    import pygltflib
    from scipy.spatial.transform import Rotation, Slerp

    doc = pygltflib.GLTF2.load(str(path))
    blob = doc.binary_blob()

    def acc(i):
        a = doc.accessors[i]
        bv = doc.bufferViews[a.bufferView]
        n = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[a.type]
        assert a.componentType == 5126 and not bv.byteStride
        return np.frombuffer(blob, np.float32, a.count * n, (bv.byteOffset or 0) + (a.byteOffset or 0)).reshape(a.count, n).astype(float)

    times = np.asarray(times, float)
    T = len(times)
    trs = {}
    for i, nd in enumerate(doc.nodes):
        if nd.matrix is not None:
            trs[i] = ("M", np.array(nd.matrix).reshape(4, 4).T)
        else:
            trs[i] = ["TRS", np.tile(nd.translation or [0, 0, 0], (T, 1)).astype(float),
                      np.tile(nd.rotation or [0, 0, 0, 1], (T, 1)).astype(float), np.tile(nd.scale or [1, 1, 1], (T, 1)).astype(float)]
    if doc.animations:
        an = doc.animations[animation]
        for ch in an.channels:
            s = an.samplers[ch.sampler]
            kt, kv = acc(s.input)[:, 0], acc(s.output)
            interp = s.interpolation or "LINEAR"
            tt = np.clip(times, kt[0], kt[-1])
            if interp == "CUBICSPLINE" and ch.target.path in ("translation", "rotation", "scale") and len(kt) > 1:
                # glTF Appendix C: [in-tangent, value, out-tangent] per key, tangents per second
                kv = kv.reshape(len(kt), 3, -1)
                k = np.clip(np.searchsorted(kt, tt, side="right") - 1, 0, len(kt) - 2)
                td = kt[k + 1] - kt[k]
                p = ((tt - kt[k]) / td)[:, None]
                val = ((2 * p**3 - 3 * p**2 + 1) * kv[k, 1] + (p**3 - 2 * p**2 + p) * td[:, None] * kv[k, 2]
                       + (-2 * p**3 + 3 * p**2) * kv[k + 1, 1] + (p**3 - p**2) * td[:, None] * kv[k + 1, 0])
                if ch.target.path == "rotation":
                    val /= np.linalg.norm(val, axis=1, keepdims=True)
                trs[ch.target.node][{"translation": 1, "rotation": 2, "scale": 3}[ch.target.path]] = val
                continue
            if interp == "CUBICSPLINE":
                kv = kv.reshape(len(kt), 3, -1)[:, 1]
            if ch.target.path == "rotation":
                val = Slerp(kt, Rotation.from_quat(kv))(tt).as_quat() if len(kt) > 1 else np.tile(kv[0], (T, 1))
            elif ch.target.path in ("translation", "scale"):
                val = np.stack([np.interp(tt, kt, kv[:, k]) for k in range(3)], 1)
            else:
                continue
            slot = {"translation": 1, "rotation": 2, "scale": 3}[ch.target.path]
            trs[ch.target.node][slot] = val
    par = {c: i for i, nd in enumerate(doc.nodes) for c in (nd.children or [])}
    world = {}

    def W(i):
        if i in world:
            return world[i]
        e = trs[i]
        if e[0] == "M":
            L = np.broadcast_to(e[1], (T, 4, 4))
        else:
            L = np.zeros((T, 4, 4))
            L[:, :3, :3] = Rotation.from_quat(e[2]).as_matrix() * e[3][:, None, :]
            L[:, :3, 3] = e[1]
            L[:, 3, 3] = 1
        world[i] = W(par[i]) @ L if i in par else L
        return world[i]

    return {(nd.name or f"node_{i}"): W(i)[:, :3, 3] for i, nd in enumerate(doc.nodes)}


@pytest.fixture(scope="session")
def own_fk():
    """``own_fk(path, times, animation=0) -> {node name: (T, 3) world positions}``, independent of retarget."""
    return _own_world_positions
