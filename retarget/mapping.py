"""Joint mapping between a source skeleton (body.json, BVH) and a target character.

Both skeletons are first labelled with the 21 *roles* of our default skeleton
(:data:`tracking.body.skeleton.DEFAULT_JOINTS`: pelvis, spine, chest, neck, head, l/r_clavicle,
l/r_shoulder (the upper arm), l/r_elbow, l/r_wrist, l/r_hip (the thigh), l/r_knee, l/r_ankle,
l/r_toe); joints with the same role are paired. Labelling (:func:`find_roles`):

1. **Exact names**: our own skeleton's names.
2. **Name hints**: each name is split into lower-case tokens (namespaces such as ``mixamorig:``
   dropped, camelCase and separators split: ``CC_Base_L_Thigh`` -> cc, base, l, thigh;
   ``LeftUpLeg`` -> left, up, leg) giving a side (l/left, r/right) and a body part (thigh, upleg,
   calf, shin, foot, toe, clavicle, shoulder, upperarm, forearm, hand, spine, neck, head, ...).
   Helpers (twist, share, roll, end, fingers, toes, face) are left out. This covers our names,
   CMU-style BVH (Hips, LHipJoint, LeftUpLeg, LeftLeg, LeftFoot, LeftToeBase, LeftShoulder,
   LeftArm, ...), Character Creator ``CC_Base_*``, Mixamo ``mixamorig:*``, 3ds Max ``Bip01 L Thigh``,
   Blender/Rigify ``thigh.L``, VRM ``J_Bip_L_UpperLeg`` and CesiumMan (``leg_joint_L_1`` ..,
   ``Skeleton_arm_joint_R__2_``: side and limb from the name, the joint's role from its place in
   the chain).
3. **Topology**: limbs are ordered chains (hip, knee, ankle, toe; clavicle, shoulder, elbow,
   wrist): joints named only "leg"/"arm" take their role from their order; the pelvis is the
   lowest common ancestor of the hips and the chest, the chest that of the two arms, the spine
   the first joint between them, the neck the first joint from the chest towards the head. When
   names give no sides at all, the branching structure and the rest geometry decide: the pelvis
   is the first joint with three long branches, the legs its two branches going down, the chest
   the next joint with three branches, the arms its two side branches; left is the side of
   ``up x forward`` (forward from the feet).
4. **Checks** on a reference pose: the trunk must be upright (pelvis to neck within 45 degrees of
   +Y) and the legs must hang below the hips; otherwise those roles are dropped with the reason
   (a quadruped such as Fox.glb fails the first).

A map file (``--map map.json``) overrides the pairing::

    {"format": "markerless.jointmap", "version": 1,
     "joints": {"<source joint or role>": "<target joint>" | null, ...}}

(a bare ``{"source": "target"}`` object is accepted too). ``null`` unpairs a source joint. Keys
may be role names (``"l_knee"``) to mean the source joint with that role. :meth:`JointMap.to_json`
writes such a file, with the roles and the unmatched joints listed for reference (what
``markerless retarget --print-map`` prints).
"""

from __future__ import annotations

import difflib
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from capture.errors import FileFormatError, RetargetError
from tracking.body.skeleton import DEFAULT_JOINTS, Skeleton

__all__ = [
    "ROLES",
    "REQUIRED_ROLES",
    "RoleMap",
    "JointPair",
    "JointMap",
    "name_tokens",
    "name_hint",
    "find_roles",
    "build_joint_map",
    "read_map_file",
    "MAP_FORMAT",
]

#: The roles, in the default skeleton's order.
ROLES: tuple[str, ...] = DEFAULT_JOINTS
#: Roles an automatic mapping must find on both sides (a user map may do without them).
REQUIRED_ROLES: tuple[str, ...] = ("pelvis", "l_hip", "l_knee", "l_ankle", "r_hip", "r_knee", "r_ankle")
#: ... and at least one of these (the upper trunk).
_TRUNK_TOP = ("chest", "neck", "head")
MAP_FORMAT = "markerless.jointmap"

_LEG_ROLES = ("hip", "knee", "ankle", "toe")
_ARM_ROLES = ("clavicle", "shoulder", "elbow", "wrist")
_LEG_PART = {"thigh": "hip", "shin": "knee", "foot": "ankle", "toe": "toe"}
_ARM_PART = {"clavicle": "clavicle", "upperarm": "shoulder", "forearm": "elbow", "hand": "wrist"}
_NOISE = {"cc", "base", "mixamorig", "bip", "bip01", "bip001", "skeleton", "joint", "jnt", "bn", "bone", "b", "def",
          "j", "rl", "sk", "mch", "org", "c", "drv", "deform", "node"}
_HELPER = {"twist", "roll", "share", "sharebone", "helper", "end", "top", "nub", "site", "tip", "ik", "pole", "target",
           "ctrl", "control", "dummy", "aux", "corrective", "tail", "fk", "goal", "null", "offset"}
_DETAIL = {"thumb", "index", "middle", "mid", "ring", "pinky", "pinkie", "little", "finger", "fingers", "carpal",
           "metacarpal", "big", "eye", "eyes", "jaw", "tongue", "teeth", "lip", "lips", "brow", "facial", "cheek",
           "nose", "ear", "breast", "ribs", "rib", "hair", "eyelid", "lid", "weapon", "prop"}
_UPRIGHT_DEG = 45.0


def name_tokens(name: str) -> list[str]:
    """Lower-case tokens of a joint name (namespace dropped; camelCase, digits, separators split)."""
    n = re.split(r"[:|]", str(name))[-1]
    parts = re.findall(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+|\d+", n)
    return [p.lower() for p in parts]


def name_hint(name: str) -> tuple[str | None, str | None]:
    """``(side, part)`` suggested by a joint name.

    side is ``"l"``, ``"r"`` or None; part one of pelvis, hiproot, spine, chest, neck, head, thigh,
    shin, foot, toe, leg, clavicle, upperarm, forearm, hand, arm, ``"helper"`` (twist, end,
    fingers, face ...) or None.
    """
    toks = name_tokens(name)
    side = None
    rest = []
    for t in toks:
        if t in ("l", "left", "lf") and side is None:
            side = "l"
        elif t in ("r", "right", "rt") and side is None:
            side = "r"
        elif not t.isdigit() and t not in _NOISE:
            rest.append(t)
    s = set(rest)
    joined = "".join(rest)
    if s & _HELPER or s & _DETAIL or "toeend" in joined or "headtop" in joined:
        return side, "helper"
    if not rest:
        return side, None
    if s & {"toe", "toes", "toebase", "ball"} or "toe" in joined:
        return side, "toe"
    if s & {"foot", "ankle", "feet"}:
        return side, "foot"
    if s & {"calf", "shin", "knee", "lowerleg"} or ("leg" in s and s & {"lower", "low"}):
        return side, "shin"
    if s & {"thigh", "upleg", "upperleg", "femur"} or ("leg" in s and s & {"up", "upper"}):
        return side, "thigh"
    if "leg" in s:
        return side, "leg"
    if s & {"hand", "wrist", "palm"}:
        return side, "hand"
    if s & {"forearm", "lowerarm", "elbow"} or ("arm" in s and s & {"fore", "lower", "low"}):
        return side, "forearm"
    if s & {"upperarm", "humerus"} or ("arm" in s and s & {"upper", "up"}):
        return side, "upperarm"
    if s & {"clavicle", "collar", "shoulder", "scapula", "clav"}:
        return side, "clavicle"
    if "arm" in s:
        return side, "arm"
    if s & {"hip", "hips"}:
        return side, ("hiproot" if side else "pelvis")
    if "pelvis" in s:
        return side, "pelvis"
    if "head" in s:
        return side, "head"
    if "neck" in s:
        return side, "neck"
    if s & {"chest", "thorax", "upperchest"}:
        return side, "chest"
    if s & {"spine", "waist", "back", "abdomen", "lowerback", "torso", "belly", "abdomen"}:
        return side, "spine"
    return side, None


# -- roles in one skeleton ----------------------------------------------------------------------


@dataclass(frozen=True)
class RoleMap:
    """Roles found in one skeleton.

    Attributes
    ----------
    joints : dict role -> joint index
    how : dict role -> ``"exact"``, ``"name"``, ``"topology"`` or ``"map"``
    problems : dict role -> reason it was not found or was dropped
    """

    joints: dict = field(default_factory=dict)
    how: dict = field(default_factory=dict)
    problems: dict = field(default_factory=dict)

    def role_of(self, joint: int) -> str | None:
        for r, j in self.joints.items():
            if j == joint:
                return r
        return None


def _ancestors(parents, j) -> list[int]:
    out = []
    while j >= 0:
        out.append(j)
        j = parents[j]
    return out  # j, parent, ..., root


def _is_ancestor(parents, a, b) -> bool:
    """True when a is b or an ancestor of b."""
    while b >= 0:
        if b == a:
            return True
        b = parents[b]
    return False


def _lca(parents, joints) -> int | None:
    joints = [j for j in joints if j is not None]
    if not joints:
        return None
    common = set(_ancestors(parents, joints[0]))
    for j in joints[1:]:
        common &= set(_ancestors(parents, j))
    for a in _ancestors(parents, joints[0]):
        if a in common:
            return a
    return None


def _path(parents, a, b) -> list[int]:
    """Joints from a (exclusive) down to b (inclusive); [] unless a is an ancestor of b."""
    out = []
    while b >= 0 and b != a:
        out.append(b)
        b = parents[b]
    return out[::-1] if b == a else []


def _chain(parents, cands: list[int]) -> list[int]:
    """The longest ancestor-to-descendant sequence among candidate joints (by depth)."""
    if not cands:
        return []
    depth = {j: len(_ancestors(parents, j)) for j in cands}
    cands = sorted(cands, key=lambda j: (depth[j], j))
    best: dict[int, list[int]] = {}
    for j in cands:
        prev = [best[i] for i in best if _is_ancestor(parents, i, j) and i != j]
        best[j] = (max(prev, key=len) if prev else []) + [j]
    return max(best.values(), key=lambda c: (len(c), -depth[c[0]]))


def _assign_chain(chain: list[int], parts: dict[int, str], part_role: dict, roles: tuple[str, ...], anchor_end: bool) -> dict[str, int]:
    """Roles for an ordered limb chain: explicit parts first, generic entries fill the gaps in order."""
    out: dict[str, int] = {}
    fixed: list[tuple[int, int]] = []  # (chain position, role index)
    for k, j in enumerate(chain):
        r = part_role.get(parts[j])
        if r is not None and r not in out:
            out[r] = j
            fixed.append((k, roles.index(r)))
    generic = [k for k, j in enumerate(chain) if j not in out.values()]
    if not fixed:
        n = min(len(generic), len(roles))
        use = roles[len(roles) - n:] if anchor_end else roles[:n]
        for k, r in zip(generic[:n] if not anchor_end else generic[-n:], use):
            out[r] = chain[k]
        return out
    for k in generic:
        lo = max((ri for kk, ri in fixed if kk < k), default=-1)
        hi = min((ri for kk, ri in fixed if kk > k), default=len(roles))
        free = [i for i in range(lo + 1, hi) if roles[i] not in out]
        if free:
            out[roles[free[0]]] = chain[k]
            fixed.append((k, free[0]))
    return out


def _positions(skeleton: Skeleton, positions) -> np.ndarray:
    if positions is None:
        return skeleton.rest_positions_m()
    p = np.asarray(positions, dtype=np.float64)
    if p.shape != (skeleton.n_joints, 3):
        raise RetargetError(f"find_roles: positions must be ({skeleton.n_joints}, 3), got {p.shape}")
    return p


def _subtree_size(parents) -> np.ndarray:
    n = np.ones(len(parents), dtype=int)
    for j in range(len(parents) - 1, 0, -1):
        n[parents[j]] += n[j]
    return n


def _topology_roles(skeleton: Skeleton, P: np.ndarray, hints, up: np.ndarray) -> dict[str, int]:
    """Roles from the branching structure and geometry alone (names give no sides)."""
    par = skeleton.parents
    J = len(par)
    size = _subtree_size(par)
    children = [[] for _ in range(J)]
    for j in range(1, J):
        children[par[j]].append(j)
    usable = [hints[j][1] != "helper" for j in range(J)]
    h = P @ up

    def branches(j):
        return [c for c in children[j] if usable[c] and size[c] >= 2]

    def members(j):
        return [k for k in range(J) if usable[k] and _is_ancestor(par, j, k)]

    def chain_to(j, k):
        return [j] + _path(par, j, k)

    order = sorted(range(J), key=lambda j: len(_ancestors(par, j)))
    pelvis = next((j for j in order if len(branches(j)) >= 3), None)
    if pelvis is None:
        return {}
    br = branches(pelvis)
    lowest = {c: min(members(c), key=lambda k: h[k]) for c in br}
    highest = {c: max(members(c), key=lambda k: h[k]) for c in br}
    legs = sorted(br, key=lambda c: h[lowest[c]])[:2]
    up_branch = max(br, key=lambda c: h[highest[c]])
    if up_branch in legs:
        return {}
    fwd = np.zeros(3)
    leg_chains = {}
    for c in legs:
        ch = [j for j in chain_to(c, lowest[c])]
        tip = max((k for k in members(c) if _is_ancestor(par, lowest[c], k) or k == lowest[c]),
                  key=lambda k: np.linalg.norm(P[k] - P[c]))
        ch = chain_to(c, tip)
        leg_chains[c] = ch
        if len(ch) >= 2:
            fwd += P[ch[-1]] - P[ch[-2]]
    fwd -= (fwd @ up) * up
    if np.linalg.norm(fwd) < 1e-9:
        fwd = np.array([0.0, 0.0, 1.0]) - up[2] * up
    left = np.cross(up, fwd)
    left /= np.linalg.norm(left) + 1e-12
    out = {"pelvis": pelvis}
    legs = sorted(legs, key=lambda c: -(P[c] - P[pelvis]) @ left)  # left first
    for side, c in zip("lr", legs):
        ch = [j for j in leg_chains[c] if np.linalg.norm(P[j] - P[par[j]]) > 1e-6]
        for r, j in zip(_LEG_ROLES, ch):
            out[f"{side}_{r}"] = j
    chest = None
    for k in chain_to(up_branch, highest[up_branch]):
        if len(branches(k)) >= 3:
            chest = k
            break
    if chest is None:
        return out
    out["chest"] = chest
    mid = _path(par, pelvis, chest)[:-1]
    if mid:
        out["spine"] = mid[0]
    cb = branches(chest)
    lateral = {c: max(abs((P[k] - P[chest]) @ left) for k in members(c)) for c in cb}
    arms = sorted(cb, key=lambda c: lateral[c], reverse=True)[:2]
    rest = [c for c in cb if c not in arms]
    arms = sorted(arms, key=lambda c: -max(((P[k] - P[chest]) @ left for k in members(c)), key=abs))
    for side, c in zip("lr", arms):
        ch = [c]
        while len(children[ch[-1]]) == 1:
            ch.append(children[ch[-1]][0])
        ch = [j for j in ch if np.linalg.norm(P[j] - P[par[j]]) > 1e-6]
        n = min(len(ch), 4)
        for r, j in zip(_ARM_ROLES[4 - n:], ch[:n]):
            out[f"{side}_{r}"] = j
    if rest:
        top = {c: max(members(c), key=lambda k: h[k]) for c in rest}
        nb = max(rest, key=lambda c: h[top[c]])
        nk = chain_to(nb, top[nb])
        out["neck"] = nk[0]
        if len(nk) > 1:
            out["head"] = nk[1]
    return out


def find_roles(skeleton: Skeleton, positions=None, *, check: bool = True, up=(0.0, 1.0, 0.0)) -> RoleMap:
    """Label a skeleton's joints with the default skeleton's roles.

    Parameters
    ----------
    skeleton : Skeleton
    positions : (J, 3) float64, metres, world, optional
        A reference pose for the topology fallback and the checks (default: the rest pose).
    check : bool
        Drop roles that fail the upright-trunk and hanging-legs checks (see the module docstring).
    up : (3,) float64
        World up direction of ``positions``.

    Returns
    -------
    RoleMap
    """
    P = _positions(skeleton, positions)
    names = skeleton.joint_names
    par = skeleton.parents
    J = skeleton.n_joints
    roles: dict[str, int] = {}
    how: dict[str, str] = {}
    problems: dict[str, str] = {}
    exact = {n: j for j, n in enumerate(names)}
    if sum(r in exact for r in ROLES) >= 10:
        for r in ROLES:
            if r in exact:
                roles[r], how[r] = exact[r], "exact"
    else:
        hints = [name_hint(n) for n in names]
        parts = {j: hints[j][1] for j in range(J)}
        for side in "lr":
            legc = [j for j in range(J) if hints[j][0] == side and parts[j] in ("thigh", "shin", "foot", "toe", "leg", "hiproot")]
            if any(parts[j] == "thigh" for j in legc):
                legc = [j for j in legc if parts[j] != "hiproot"]
            else:
                parts.update({j: "thigh" for j in legc if parts[j] == "hiproot"})
            for r, j in _assign_chain(_chain(par, legc), parts, _LEG_PART, _LEG_ROLES, anchor_end=False).items():
                roles[f"{side}_{r}"], how[f"{side}_{r}"] = j, "name"
            armc = [j for j in range(J) if hints[j][0] == side and parts[j] in ("clavicle", "upperarm", "forearm", "hand", "arm")]
            for r, j in _assign_chain(_chain(par, armc), parts, _ARM_PART, _ARM_ROLES, anchor_end=True).items():
                roles[f"{side}_{r}"], how[f"{side}_{r}"] = j, "name"
        if not any(k in roles for k in ("l_hip", "r_hip", "l_shoulder", "r_shoulder")):
            upv = np.asarray(up, dtype=np.float64)
            for r, j in _topology_roles(skeleton, P, hints, upv / np.linalg.norm(upv)).items():
                roles[r], how[r] = j, "topology"
        # trunk
        arm_tops = [next((roles.get(f"{s}_{r}") for r in _ARM_ROLES if f"{s}_{r}" in roles), None) for s in "lr"]
        if "chest" not in roles:
            if all(a is not None for a in arm_tops):
                c = _lca(par, arm_tops)
                if c is not None and c not in roles.values():
                    roles["chest"], how["chest"] = c, "topology"
            if "chest" not in roles:
                named = [j for j in range(J) if parts[j] == "chest"]
                if named:
                    roles["chest"], how["chest"] = named[0], "name"
        heads = [j for j in range(J) if parts[j] == "head" and ("chest" not in roles or _is_ancestor(par, roles["chest"], j))]
        top = roles.get("chest", heads[0] if heads else None)
        if "pelvis" not in roles:
            p = _lca(par, [roles.get("l_hip"), roles.get("r_hip"), top])
            if p is not None and p not in roles.values():
                roles["pelvis"], how["pelvis"] = p, "topology"
            else:
                named = [j for j in range(J) if parts[j] == "pelvis"]
                if named:
                    roles["pelvis"], how["pelvis"] = named[0], "name"
        if "pelvis" in roles and "chest" in roles and "spine" not in roles:
            mid = _path(par, roles["pelvis"], roles["chest"])[:-1]
            if mid:
                roles["spine"], how["spine"] = mid[0], "topology"
        if "chest" in roles and ("neck" not in roles or "head" not in roles):
            c = roles["chest"]
            if heads and "head" not in roles:
                roles["head"], how["head"] = heads[0], "name"
            if "head" in roles and "neck" not in roles:
                mid = _path(par, c, roles["head"])[:-1]
                if mid:
                    roles["neck"], how["neck"] = mid[0], "topology"
            if "head" not in roles:
                necks = [j for j in range(J) if parts[j] == "neck" and _is_ancestor(par, c, j)]
                if necks:
                    ch = _chain(par, necks)
                    roles["neck"], how["neck"] = ch[0], "name"
                    if len(ch) > 1:
                        roles["head"], how["head"] = ch[-1], "name"
    # duplicates: one joint, one role
    seen: dict[int, str] = {}
    for r in list(roles):
        j = roles[r]
        if j in seen:
            problems[r] = f"joint {names[j]!r} already has role {seen[j]}"
            del roles[r], how[r]
        else:
            seen[j] = r
    if check:
        _check_roles(skeleton, P, np.asarray(up, dtype=np.float64), roles, how, problems)
    for r in ROLES:
        if r not in roles and r not in problems:
            problems[r] = "no joint found by name or topology"
    return RoleMap(roles, how, problems)


def _check_roles(skeleton, P, up, roles, how, problems) -> None:
    names = skeleton.joint_names
    up = up / np.linalg.norm(up)
    pel = roles.get("pelvis")
    top = next((roles[r] for r in ("neck", "head", "chest") if r in roles), None)
    if pel is not None and top is not None:
        v = P[top] - P[pel]
        ang = np.degrees(np.arccos(np.clip((v @ up) / (np.linalg.norm(v) + 1e-12), -1, 1)))
        if ang > _UPRIGHT_DEG:
            why = (f"the trunk {names[pel]} -> {names[top]} is {ang:.0f} deg from vertical in the reference pose "
                   "(not an upright biped: a quadruped, or a file that is not Y-up?)")
            for r in ("spine", "chest", "neck", "head") + tuple(f"{s}_{a}" for s in "lr" for a in _ARM_ROLES):
                if r in roles:
                    problems[r] = why
                    del roles[r], how[r]
    for s in "lr":
        h, a = roles.get(f"{s}_hip"), roles.get(f"{s}_ankle")
        k = roles.get(f"{s}_knee")
        if h is None or a is None or k is None:
            continue
        L = np.linalg.norm(P[k] - P[h]) + np.linalg.norm(P[a] - P[k])
        drop = (P[h] - P[a]) @ up
        if L <= 0 or drop < 0.5 * L:
            why = (f"the leg {names[h]} -> {names[a]} does not hang below the hip in the reference pose "
                   f"(drop {drop:.3g} for a length of {L:.3g})")
            for r in _LEG_ROLES:
                if f"{s}_{r}" in roles:
                    problems[f"{s}_{r}"] = why
                    del roles[f"{s}_{r}"], how[f"{s}_{r}"]


# -- pairing ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class JointPair:
    """One source joint driving one target joint."""

    source: int
    target: int
    role: str | None
    how: str


@dataclass(frozen=True)
class JointMap:
    """The pairing of a source skeleton's joints with a target skeleton's.

    Attributes
    ----------
    source_names, target_names : tuple of str
    pairs : tuple of JointPair, in target joint order
    source_roles, target_roles : RoleMap
        Roles of each side, updated by the pairs (a user map can give roles).
    unmapped : tuple of (role, reason)
        Roles without a pair.
    user_map : bool
        True when a map file contributed.
    """

    source_names: tuple[str, ...]
    target_names: tuple[str, ...]
    pairs: tuple[JointPair, ...]
    source_roles: RoleMap
    target_roles: RoleMap
    unmapped: tuple[tuple[str, str], ...]
    user_map: bool = False

    def pair(self, role: str) -> JointPair | None:
        for p in self.pairs:
            if p.role == role:
                return p
        return None

    def source_of(self, target: int) -> int | None:
        for p in self.pairs:
            if p.target == target:
                return p.source
        return None

    def check(self, target_label: str, source_label: str = "the source") -> None:
        """Raise RetargetError listing the required roles without a pair (automatic maps only)."""
        if not self.pairs:
            raise RetargetError(f"{target_label}: no joint of {source_label} could be paired with a joint of the target; "
                                "write a map file (--map map.json) pairing them")
        if self.user_map:
            return
        missing = [r for r in REQUIRED_ROLES if self.pair(r) is None]
        if all(self.pair(r) is None for r in _TRUNK_TOP):
            missing.append("chest/neck/head")
        if missing:
            lines = [f"{r}: {why}" for r, why in self.unmapped]
            raise RetargetError(
                f"{target_label}: cannot map a human skeleton onto this character automatically; could not map "
                f"{', '.join(r for r, _ in self.unmapped)} ({'; '.join(lines)}). Write a map file pairing the joints "
                "you want animated (--map map.json; markerless retarget --print-map shows the format and what was matched)"
            )

    def to_json(self, *, source_label: str = "", target_label: str = "") -> dict:
        """The map as a map-file document (plus informative ``roles`` and ``unmapped`` fields).

        ``joints`` lists every pair, and ``null`` for source joints with a role but no pair, so the
        document read back as a map file gives this very pairing.
        """
        joints: dict = {self.source_names[p.source]: self.target_names[p.target] for p in self.pairs}
        paired = {p.source for p in self.pairs}
        for r, j in self.source_roles.joints.items():
            if j not in paired:
                joints[self.source_names[j]] = None
        return {
            "format": MAP_FORMAT,
            "version": 1,
            "source": source_label,
            "target": target_label,
            "joints": joints,
            "roles": {p.role: {"source": self.source_names[p.source], "target": self.target_names[p.target], "how": p.how}
                      for p in self.pairs if p.role},
            "unmapped": {r: why for r, why in self.unmapped},
            "unmatched_target_joints": [n for j, n in enumerate(self.target_names) if all(p.target != j for p in self.pairs)],
        }

    def rows(self) -> list[dict]:
        """One row per pair, for printing."""
        return [{"role": p.role or "", "source": self.source_names[p.source], "target": self.target_names[p.target],
                 "how": p.how} for p in self.pairs]


def _close(name: str, names) -> str:
    c = difflib.get_close_matches(str(name), list(names), n=3)
    return f" (did you mean {', '.join(map(repr, c))}?)" if c else ""


def read_map_file(path: str | os.PathLike) -> dict[str, str | None]:
    """Read a map file (see the module docstring): ``{source joint or role: target joint or None}``.

    Raises
    ------
    FileFormatError
        Missing file, bad JSON, wrong format/version, or entries that are not strings/null.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileFormatError(path, "map file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise FileFormatError(path, f"cannot read map file ({e})") from None
    except json.JSONDecodeError as e:
        raise FileFormatError(path, f"not valid JSON at line {e.lineno} column {e.colno}: {e.msg}") from None
    if not isinstance(doc, dict):
        raise FileFormatError(path, "expected a JSON object")
    if "format" in doc:
        if doc["format"] != MAP_FORMAT:
            raise FileFormatError(path, f"expected {MAP_FORMAT!r}, found {doc['format']!r}", field="format")
        if doc.get("version") != 1:
            raise FileFormatError(path, f"unsupported version {doc.get('version')!r}; this markerless reads version 1", field="version")
        joints = doc.get("joints")
        if not isinstance(joints, dict):
            raise FileFormatError(path, "missing or not an object", field="joints")
    else:
        joints = doc
    out: dict[str, str | None] = {}
    for k, v in joints.items():
        if v is not None and not isinstance(v, str):
            raise FileFormatError(path, f"expected a target joint name or null, got {v!r}", field=f"joints.{k}")
        out[str(k)] = v
    return out


def build_joint_map(
    source: Skeleton,
    target: Skeleton,
    *,
    source_positions=None,
    target_positions=None,
    user_map: Mapping[str, str | None] | None = None,
    map_label: str = "map",
) -> JointMap:
    """Pair a source skeleton's joints with a target's.

    Parameters
    ----------
    source, target : Skeleton
    source_positions, target_positions : (J, 3) float64, metres, world, optional
        Reference poses (source: an upright frame of the motion; target: its bind pose).
    user_map : mapping, optional
        ``{source joint or role: target joint or None}`` overriding the automatic pairs.
    map_label : str
        The map file's name, for messages.

    Raises
    ------
    RetargetError
        A user map naming joints that do not exist (the message names them), or pairing two
        source joints with one target joint.
    """
    sr = find_roles(source, source_positions)
    tr = find_roles(target, target_positions)
    s_roles, t_roles = dict(sr.joints), dict(tr.joints)
    s_how, t_how = dict(sr.how), dict(tr.how)
    by_target: dict[int, JointPair] = {}
    for r in ROLES:
        if r in s_roles and r in t_roles:
            how = "exact" if sr.how[r] == tr.how[r] == "exact" else ("name" if "topology" not in (sr.how[r], tr.how[r]) else "topology")
            by_target[t_roles[r]] = JointPair(s_roles[r], t_roles[r], r, how)
    if user_map:
        sidx = {n: j for j, n in enumerate(source.joint_names)}
        tidx = {n: j for j, n in enumerate(target.joint_names)}
        bad = []
        entries = []
        for k, v in user_map.items():
            if k in sidx:
                s = sidx[k]
            elif k in ROLES and k in s_roles:
                s = s_roles[k]
            else:
                bad.append(f"source joint {k!r} is not in the source skeleton{_close(k, source.joint_names)}")
                continue
            if v is not None and v not in tidx:
                bad.append(f"target joint {v!r} (for {k!r}) is not in the target{_close(v, target.joint_names)}")
                continue
            entries.append((s, None if v is None else tidx[v]))
        if bad:
            raise RetargetError(f"{map_label}: " + "; ".join(bad))
        for s, t in entries:
            for tt in [tt for tt, p in by_target.items() if p.source == s or tt == t]:
                del by_target[tt]
            if t is None:
                continue
            role = sr.role_of(s) or tr.role_of(t)
            if role is not None:
                # the pair defines the role on both sides
                for d, hw, j in ((s_roles, s_how, s), (t_roles, t_how, t)):
                    for rr in [rr for rr, jj in d.items() if jj == j or rr == role]:
                        del d[rr]
                        hw.pop(rr, None)
                    d[role], hw[role] = j, "map"
                for tt in [tt for tt, p in by_target.items() if p.role == role]:
                    del by_target[tt]
            by_target[t] = JointPair(s, t, role, "map")
    pairs = tuple(by_target[t] for t in sorted(by_target))
    paired = {p.role for p in pairs if p.role}
    unmapped = []
    for r in ROLES:
        if r in paired:
            continue
        why = []
        if r not in s_roles:
            why.append(f"source: {sr.problems.get(r, 'not found')}")
        if r not in t_roles:
            why.append(f"target: {tr.problems.get(r, 'not found')}")
        if not why:
            why.append("unpaired by the map file")
        unmapped.append((r, "; ".join(why)))
    return JointMap(
        source.joint_names,
        target.joint_names,
        pairs,
        RoleMap(s_roles, s_how, dict(sr.problems)),
        RoleMap(t_roles, t_how, dict(tr.problems)),
        tuple(unmapped),
        bool(user_map),
    )
