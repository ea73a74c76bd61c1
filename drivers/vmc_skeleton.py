"""The Unity humanoid skeleton of a VMC stream: the bones (HumanBodyBones), their parents, the quaternion algebra
and the forward kinematics that turn local bone poses into world joint positions; Unity's left-handed frame made
right-handed. Pure numbers: no OSC, no sockets (`drivers/vmc.py` says what VMC sends and assumes)."""

from __future__ import annotations

import math

import numpy as np

# Unity's HumanBodyBones, in enum order (LastBone excluded): the marker names of a VMC stream.
HUMAN_BONES: tuple[str, ...] = (
    "Hips", "LeftUpperLeg", "RightUpperLeg", "LeftLowerLeg", "RightLowerLeg", "LeftFoot", "RightFoot",
    "Spine", "Chest", "Neck", "Head", "LeftShoulder", "RightShoulder", "LeftUpperArm", "RightUpperArm",
    "LeftLowerArm", "RightLowerArm", "LeftHand", "RightHand", "LeftToes", "RightToes", "LeftEye", "RightEye",
    "Jaw",
    "LeftThumbProximal", "LeftThumbIntermediate", "LeftThumbDistal",
    "LeftIndexProximal", "LeftIndexIntermediate", "LeftIndexDistal",
    "LeftMiddleProximal", "LeftMiddleIntermediate", "LeftMiddleDistal",
    "LeftRingProximal", "LeftRingIntermediate", "LeftRingDistal",
    "LeftLittleProximal", "LeftLittleIntermediate", "LeftLittleDistal",
    "RightThumbProximal", "RightThumbIntermediate", "RightThumbDistal",
    "RightIndexProximal", "RightIndexIntermediate", "RightIndexDistal",
    "RightMiddleProximal", "RightMiddleIntermediate", "RightMiddleDistal",
    "RightRingProximal", "RightRingIntermediate", "RightRingDistal",
    "RightLittleProximal", "RightLittleIntermediate", "RightLittleDistal",
    "UpperChest",
)


def _parents() -> dict[str, str | None]:
    """The humanoid parent of every bone, with all optional bones present (Hips' parent is the root)."""
    p: dict[str, str | None] = {"Hips": None, "Spine": "Hips", "Chest": "Spine", "UpperChest": "Chest",
                                "Neck": "UpperChest", "Head": "Neck", "LeftEye": "Head", "RightEye": "Head",
                                "Jaw": "Head"}
    for side in ("Left", "Right"):
        p[f"{side}UpperLeg"] = "Hips"
        p[f"{side}LowerLeg"] = f"{side}UpperLeg"
        p[f"{side}Foot"] = f"{side}LowerLeg"
        p[f"{side}Toes"] = f"{side}Foot"
        p[f"{side}Shoulder"] = "UpperChest"
        p[f"{side}UpperArm"] = f"{side}Shoulder"
        p[f"{side}LowerArm"] = f"{side}UpperArm"
        p[f"{side}Hand"] = f"{side}LowerArm"
        for finger in ("Thumb", "Index", "Middle", "Ring", "Little"):
            p[f"{side}{finger}Proximal"] = f"{side}Hand"
            p[f"{side}{finger}Intermediate"] = f"{side}{finger}Proximal"
            p[f"{side}{finger}Distal"] = f"{side}{finger}Intermediate"
    return p


PARENTS: dict[str, str | None] = _parents()
BONE_INDEX: dict[str, int] = {name: i for i, name in enumerate(HUMAN_BONES)}
# Rows ordered so that every ancestor comes before its descendants (the enum order does not: UpperChest is last).
_DEPTH = {b: 0 for b in HUMAN_BONES}
for _b in HUMAN_BONES:
    _a = PARENTS[_b]
    while _a is not None:
        _DEPTH[_b] += 1
        _a = PARENTS[_a]
TOPOLOGICAL: tuple[str, ...] = tuple(sorted(HUMAN_BONES, key=lambda b: (_DEPTH[b], BONE_INDEX[b])))


Vec = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # x, y, z, w (the order VMC sends)


def quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product of quaternions stored (x, y, z, w), as Unity's ``a * b``."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def quat_rotate(q: Quat, v: Vec) -> Vec:
    """Rotate the vector `v` by the unit quaternion `q` (x, y, z, w), as Unity's ``q * v``."""
    x, y, z, w = q
    vx, vy, vz = v
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)  # t = 2 u x v
    return (vx + w * tx + (y * tz - z * ty),  # v + w t + u x t
            vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


def unit_quaternion(q) -> Quat | None:
    """`q` normalised, or None if it is (nearly) zero or not finite."""
    x, y, z, w = (float(c) for c in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not (n > 1e-6 and math.isfinite(n)):
        return None
    return (x / n, y / n, z / n, w / n)


def forward_kinematics(root_position, root_rotation, local: dict, known: set[str] | None = None) -> np.ndarray:
    """World positions `[len(HUMAN_BONES), 3]` float64 in Unity's coordinates (NaN where not computable).

    Args:
        root_position, root_rotation: the root's world pose (xyz; unit quaternion xyzw).
        local: bone name → (local position xyz, local unit rotation xyzw) for the bones of this frame.
        known: the bones the sender has ever sent (default: those in `local`); a bone's parent is its nearest
            known ancestor, and a known parent missing from `local` makes the bone NaN.
    """
    known = set(local) if known is None else known
    pos = np.full((len(HUMAN_BONES), 3), np.nan)
    root = (tuple(map(float, root_position)), tuple(map(float, root_rotation)))
    world: dict[str, tuple[Vec, Quat]] = {}
    rows, values = [], []
    for bone in TOPOLOGICAL:
        pose = local.get(bone)
        if pose is None:
            continue
        parent = PARENTS[bone]
        while parent is not None and parent not in known:
            parent = PARENTS[parent]
        base = root if parent is None else world.get(parent)
        if base is None:
            continue  # a known parent is missing from this frame: no place to hang this bone
        (px, py, pz), (x, y, z, w) = base
        lp, lq = pose
        vx, vy, vz = float(lp[0]), float(lp[1]), float(lp[2])
        bx, by, bz, bw = float(lq[0]), float(lq[1]), float(lq[2]), float(lq[3])
        tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)  # `quat_rotate`
        wp = (px + (vx + w * tx + (y * tz - z * ty)),
              py + (vy + w * ty + (z * tx - x * tz)),
              pz + (vz + w * tz + (x * ty - y * tx)))
        world[bone] = (wp, (w * bx + x * bw + y * bz - z * by,  # `quat_mul` (base, local)
                            w * by - x * bz + y * bw + z * bx,
                            w * bz + x * by - y * bx + z * bw,
                            w * bw - x * bx - y * by - z * bz))
        rows.append(BONE_INDEX[bone])
        values.append(wp)
    if rows:
        pos[rows] = values
    return pos


# The fast path: every bone a 4x4 transform, composed with its ancestors by pointer jumping (round r composes
# each row with the row 2**r links up), so the whole tree takes `_JUMPS` batched matrix products, not 55 steps.
N_BONES = len(HUMAN_BONES)
_ROOT, _TOP = N_BONES, N_BONES + 1  # rows of the root pose and of the identity the root hangs from
_JUMPS = 4
assert 2**_JUMPS >= max(_DEPTH.values()) + 2, "too few rounds for the deepest chain (bone .. Hips, root, top)"


def _rotation_map() -> tuple[np.ndarray, np.ndarray]:
    """(A, c) such that flat(M) = flat(q qᵀ) · A + c is the 4x4 transform rotating by the unit quaternion
    q = (x, y, z, w), translation 0: R = I + 2 [[-yy-zz, xy-wz, xz+wy], [xy+wz, -xx-zz, yz-wx], [xz-wy, yz+wx, -xx-yy]]."""
    k = {c: i for i, c in enumerate("xyzw")}
    terms = {(0, 0): "-yy -zz", (0, 1): "+xy -wz", (0, 2): "+xz +wy", (1, 0): "+xy +wz", (1, 1): "-xx -zz",
             (1, 2): "+yz -wx", (2, 0): "+xz -wy", (2, 1): "+yz +wx", (2, 2): "-xx -yy"}
    a, c = np.zeros((16, 16)), np.zeros(16)
    for (row, col), text in terms.items():
        for term in text.split():
            a[4 * k[term[1]] + k[term[2]], 4 * row + col] += 2.0 if term[0] == "+" else -2.0
    c[[0, 5, 10, 15]] = 1.0
    return a, c


_ROTATION_MAP, _ROTATION_CONST = _rotation_map()
_JUMP_CACHE: dict[bytes, tuple[np.ndarray, ...]] = {}  # known mask → the ancestor rows of each round


def _jump_rows(known: np.ndarray) -> tuple[np.ndarray, ...]:
    """The ancestor row of every row in each round, bones hung from their nearest known ancestor."""
    key = known.tobytes()
    rows = _JUMP_CACHE.get(key)
    if rows is None:
        up = np.empty(N_BONES + 2, dtype=np.intp)
        up[_ROOT] = up[_TOP] = _TOP
        for b, name in enumerate(HUMAN_BONES):
            parent = PARENTS[name]
            while parent is not None and not known[BONE_INDEX[parent]]:
                parent = PARENTS[parent]
            up[b] = _ROOT if parent is None else BONE_INDEX[parent]
        rounds = [up]
        for _ in range(_JUMPS - 1):
            rounds.append(rounds[-1][rounds[-1]])
        if len(_JUMP_CACHE) >= 256:  # a handful of masks occur in a stream; garbage must not grow memory
            _JUMP_CACHE.clear()
        rows = _JUMP_CACHE[key] = tuple(rounds)
    return rows


def forward_kinematics_rows(root_position, root_rotation, positions: np.ndarray, rotations: np.ndarray,
                            present: np.ndarray, known: np.ndarray) -> np.ndarray:
    """`forward_kinematics` on arrays: world positions `[len(HUMAN_BONES), 3]` float64, Unity's coordinates.

    Args:
        root_position, root_rotation: the root's world pose (xyz; unit quaternion xyzw).
        positions, rotations: `[55, 3]` local positions and `[55, 4]` unit local rotations (xyzw), rows in
            `HUMAN_BONES` order; only the rows flagged `present` are read.
        present: bool `[55]`, the bones of this frame; known: bool `[55]`, the bones the sender has ever sent.
    """
    q = np.empty((N_BONES + 2, 4))
    q[:N_BONES] = rotations
    q[_ROOT] = root_rotation
    q[_TOP] = (0.0, 0.0, 0.0, 1.0)
    m = ((q[:, :, None] * q[:, None, :]).reshape(-1, 16) @ _ROTATION_MAP + _ROTATION_CONST).reshape(-1, 4, 4)
    m[:N_BONES, :3, 3] = positions
    m[_ROOT, :3, 3] = root_position
    lost = known & ~present
    if lost.any():
        m[:N_BONES][lost] = np.nan  # a known bone lost from this frame: nowhere to hang its descendants
    ancestors, composed = np.empty_like(m), np.empty_like(m)
    for up in _jump_rows(known):
        m.take(up, axis=0, out=ancestors)
        np.matmul(ancestors, m, out=composed)
        m, composed = composed, m
    out = m[:N_BONES, :3, 3]
    if not present.all():
        out[~present] = np.nan
    return out


def unity_to_right_handed(positions: np.ndarray) -> np.ndarray:
    """Unity (left-handed, Y up, Z forward) → right-handed Y up, float32: negate Z (beyond float32 → NaN)."""
    with np.errstate(over="ignore"):
        out = np.array(positions, dtype=np.float32)
    out[..., 2] = -out[..., 2]
    out[~np.isfinite(out).all(axis=-1)] = np.nan  # beyond float32: no position
    return out
