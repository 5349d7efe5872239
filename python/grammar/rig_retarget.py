"""Carrying a fitted SMPL-22 motion onto another humanoid skeleton (an animator's rig), in numpy:
the bone map (proposed from the bones' names or the hierarchy's shape, saved as JSON), the transfer
by world-space orientation with the two rest poses aligned, foot locking from the fit's contact
curves by two-bone IK, and the retarget error. Blender's side (reading armatures, baking keys) is
the add-on's `rig.py`; nothing here imports bpy.

    >>> target = Skeleton(names, parents, rest, tails)          # Bone.matrix_local etc.
    >>> bone_map, convention = propose_bone_map(target)         # {"left_hip": "thigh.L", ...}
    >>> motion = transfer(source, target, bone_map)            # source: SourceMotion
    >>> motion.rotations.shape                                   # T x bones x 4 (w, x, y, z), pose-basis

Conventions. A target bone's rest matrix is Blender's `Bone.matrix_local`: armature space, the
bone's Y axis along it, the head its translation. A pose is the bones' basis quaternions (local to
the rest, as `PoseBone.rotation_quaternion`) and the root bone's basis location. World positions
are metres, z up; the ground is n.p + d = 0. Left is +X of an armature at rest (Blender's
characters face -Y).
"""
from __future__ import annotations

import dataclasses
import json
import re

import numpy as np

from . import _native

JOINT_NAMES = tuple(_native.JOINT_NAMES)
PARENTS = tuple(int(p) for p in _native.PARENTS)
CONTACT_JOINTS = tuple(JOINT_NAMES[j] for j in _native.CONTACT_JOINTS)  # the contacts' columns
LEG_JOINTS = ("left_hip", "left_knee", "left_ankle", "right_hip", "right_knee", "right_ankle")
REQUIRED_JOINTS = ("pelvis",) + LEG_JOINTS  # a map without these cannot move the body over the ground
BONE_MAP_FORMAT = "grammar-bone-map"
BONE_MAP_VERSION = 1
CONTACT_THRESHOLD = 0.5  # a contact curve at or above this locks the joint
LOCK_BLEND_FRAMES = 4  # a lock fades in and out over this many frames on each side

# The joint whose direction from a joint says where the joint's bone points (its child along the limb).
_LIMB_CHILD = {"pelvis": "spine1", "spine1": "spine2", "spine2": "spine3", "spine3": "neck", "neck": "head",
               "left_hip": "left_knee", "left_knee": "left_ankle", "left_ankle": "left_foot",
               "right_hip": "right_knee", "right_knee": "right_ankle", "right_ankle": "right_foot",
               "left_collar": "left_shoulder", "left_shoulder": "left_elbow", "left_elbow": "left_wrist",
               "right_collar": "right_shoulder", "right_shoulder": "right_elbow", "right_elbow": "right_wrist"}

# Name conventions: SMPL joint -> bone name, left side; {L} / {l} / {Left} / {left} become the side.
CONVENTIONS = {
    "rigify": {  # a generated Rigify rig, driven through its FK controls
        "pelvis": "torso", "spine1": "spine_fk.001", "spine2": "spine_fk.002", "spine3": "spine_fk.003",
        "neck": "neck", "head": "head", "left_collar": "shoulder.{L}", "left_shoulder": "upper_arm_fk.{L}",
        "left_elbow": "forearm_fk.{L}", "left_wrist": "hand_fk.{L}", "left_hip": "thigh_fk.{L}",
        "left_knee": "shin_fk.{L}", "left_ankle": "foot_fk.{L}", "left_foot": "toe_fk.{L}"},
    "rigify_metarig": {
        "pelvis": "spine", "spine1": "spine.001", "spine2": "spine.002", "spine3": "spine.003",
        "neck": "spine.004", "head": "spine.006", "left_collar": "shoulder.{L}", "left_shoulder": "upper_arm.{L}",
        "left_elbow": "forearm.{L}", "left_wrist": "hand.{L}", "left_hip": "thigh.{L}", "left_knee": "shin.{L}",
        "left_ankle": "foot.{L}", "left_foot": "toe.{L}"},
    "mixamo": {  # any namespace ("mixamorig:", "mixamorig1:") is dropped before matching
        "pelvis": "Hips", "spine1": "Spine", "spine2": "Spine1", "spine3": "Spine2", "neck": "Neck",
        "head": "Head", "left_collar": "{Left}Shoulder", "left_shoulder": "{Left}Arm",
        "left_elbow": "{Left}ForeArm", "left_wrist": "{Left}Hand", "left_hip": "{Left}UpLeg",
        "left_knee": "{Left}Leg", "left_ankle": "{Left}Foot", "left_foot": "{Left}ToeBase"},
    "unreal": {  # the UE4 mannequin and MetaHuman body
        "pelvis": "pelvis", "spine1": "spine_01", "spine2": "spine_02", "spine3": "spine_03", "neck": "neck_01",
        "head": "head", "left_collar": "clavicle_{l}", "left_shoulder": "upperarm_{l}",
        "left_elbow": "lowerarm_{l}", "left_wrist": "hand_{l}", "left_hip": "thigh_{l}", "left_knee": "calf_{l}",
        "left_ankle": "foot_{l}", "left_foot": "ball_{l}"},
    "cmu_bvh": {
        "pelvis": "Hips", "spine1": "LowerBack", "spine2": "Spine", "spine3": "Spine1", "neck": "Neck",
        "head": "Head", "left_collar": "{Left}Shoulder", "left_shoulder": "{Left}Arm",
        "left_elbow": "{Left}ForeArm", "left_wrist": "{Left}Hand", "left_hip": "{Left}UpLeg",
        "left_knee": "{Left}Leg", "left_ankle": "{Left}Foot", "left_foot": "{Left}ToeBase"},
    "smpl": {j: j.replace("left_", "{left}_") for j in JOINT_NAMES if not j.startswith("right_")},
}

# Generic names of each joint's bone (lower case, separators and the side dropped), for rigs that
# follow no convention above but say left and right with .L/.R, _l/_r, Left/Right or L_/R_.
_SYNONYMS = {
    "pelvis": ("hips", "pelvis", "hip", "root"), "neck": ("neck", "neck1", "neck01"), "head": ("head",),
    "left_hip": ("thigh", "upleg", "upperleg", "hip", "femur"),
    "left_knee": ("shin", "calf", "leg", "lowerleg", "knee", "shank"),
    "left_ankle": ("foot", "ankle"), "left_foot": ("toe", "toes", "toebase", "ball", "toe1"),
    "left_collar": ("clavicle", "collar", "shoulder"), "left_shoulder": ("upperarm", "arm", "shoulder"),
    "left_elbow": ("forearm", "lowerarm", "elbow"), "left_wrist": ("hand", "wrist"),
}
_SIDE_PATTERNS = (  # (regex, side) on the bare name; the match is removed to leave the core
    (r"[._\s-]l$|^l[._\s-]|left", "left"), (r"[._\s-]r$|^r[._\s-]|right", "right"),
    (r"^l(?=[A-Z])", "left"), (r"^r(?=[A-Z])", "right"),
)


@dataclasses.dataclass(frozen=True)
class Skeleton:
    """A target armature at rest. names: N bone names; parents: N indices (-1 for a root), each
    parent before its children; rest: N x 4 x 4 armature-space rest matrices (Bone.matrix_local);
    tails: N x 3 armature-space tails; world: 4 x 4 the armature object's matrix; constrained: N
    flags, the bones whose pose constraints set (a control rig's mechanism; default none)."""
    names: tuple
    parents: np.ndarray
    rest: np.ndarray
    tails: np.ndarray
    world: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))
    constrained: tuple = ()

    def __post_init__(self):
        n = len(self.names)
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "parents", np.asarray(self.parents, dtype=np.int64).reshape(-1))
        object.__setattr__(self, "rest", np.asarray(self.rest, dtype=np.float64))
        object.__setattr__(self, "tails", np.asarray(self.tails, dtype=np.float64))
        object.__setattr__(self, "world", np.asarray(self.world, dtype=np.float64))
        object.__setattr__(self, "constrained", tuple(bool(c) for c in self.constrained) or (False,) * n)
        if len(self.constrained) != n:
            raise ValueError(f"Skeleton.constrained: expected {n} flags, got {len(self.constrained)}")
        if n == 0:
            raise ValueError("the target skeleton has no bones")
        for field, shape in (("parents", (n,)), ("rest", (n, 4, 4)), ("tails", (n, 3)), ("world", (4, 4))):
            if getattr(self, field).shape != shape:
                raise ValueError(f"Skeleton.{field}: expected shape {shape}, got {getattr(self, field).shape}")
        for b, p in enumerate(self.parents):
            if not -1 <= p < b:
                raise ValueError(f"Skeleton.parents: bone {self.names[b]!r} has parent index {p}; every parent "
                                 "must come before its children")
        if not np.isfinite(self.rest).all() or not np.isfinite(self.world).all():
            raise ValueError("Skeleton: the rest matrices or the object's matrix hold NaN or infinity")
        rigid_scale(self.world, "the target armature object")

    @property
    def heads(self) -> np.ndarray:
        return self.rest[:, :3, 3]

    def index(self, name: str) -> int:
        return self.names.index(name)

    def world_points(self, points: np.ndarray) -> np.ndarray:
        return points @ self.world[:3, :3].T + self.world[:3, 3]


def rigid_scale(matrix: np.ndarray, what: str) -> float:
    """The uniform scale of a 4 x 4 object matrix whose 3 x 3 part is a rotation times it; raises
    ValueError for a mirrored, flattened or unevenly scaled one (apply the scale first)."""
    M = np.asarray(matrix, dtype=np.float64)[:3, :3]
    det = np.linalg.det(M)
    scale = float(np.cbrt(det)) if det > 0 else 0.0
    if scale <= 1e-9 or np.abs(M.T @ M / scale ** 2 - np.eye(3)).max() > 1e-4:
        raise ValueError(f"{what} is mirrored, flattened or scaled unevenly (scale {np.linalg.norm(M, axis=0).round(4)},"
                         f" determinant {det:.3g}); apply its scale first (Object > Apply > Scale)")
    return scale


@dataclasses.dataclass
class SourceMotion:
    """The fitted motion in world space: joints T x 22 x 3; rotations T x 22 x 3 x 3, each joint's
    world rotation relative to its rest (an SMPL rest bone has the identity orientation); rest:
    22 x 3 rest joint positions in world space, standing on the ground; ground (4,) n.p + d = 0;
    contacts T x 9 (CONTACT_JOINTS order) or None; fps; rest_up, the rest pose's up in world space."""
    joints: np.ndarray
    rotations: np.ndarray
    rest: np.ndarray
    ground: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 0.0, 1.0, 0.0]))
    contacts: np.ndarray | None = None
    fps: float = 30.0
    rest_up: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))  # up at rest

    def __post_init__(self):
        self.rest_up = np.asarray(self.rest_up, dtype=np.float64) / np.linalg.norm(self.rest_up)
        self.joints = np.asarray(self.joints, dtype=np.float64)
        self.rotations = np.asarray(self.rotations, dtype=np.float64)
        T = len(self.joints)
        for field, shape in (("joints", (T, 22, 3)), ("rotations", (T, 22, 3, 3)), ("rest", (22, 3))):
            value = np.asarray(getattr(self, field), dtype=np.float64)
            if value.shape != shape:
                raise ValueError(f"SourceMotion.{field}: expected shape {shape}, got {value.shape}")
            if not np.isfinite(value).all():
                raise ValueError(f"SourceMotion.{field} holds NaN or infinity")
            setattr(self, field, value)
        if T == 0:
            raise ValueError("SourceMotion: the motion has no frames")
        g = np.asarray(self.ground, dtype=np.float64)
        if g.shape != (4,) or not np.isfinite(g).all() or np.linalg.norm(g[:3]) < 1e-9:
            raise ValueError(f"SourceMotion.ground: expected a plane (nx, ny, nz, d) with a normal, got {g}")
        self.ground = g / np.linalg.norm(g[:3])
        if self.contacts is not None:
            self.contacts = np.asarray(self.contacts, dtype=np.float64)
            if self.contacts.shape != (T, len(CONTACT_JOINTS)):
                raise ValueError(f"SourceMotion.contacts: expected shape {(T, len(CONTACT_JOINTS))}, "
                                 f"got {self.contacts.shape}")

    @property
    def num_frames(self) -> int:
        return len(self.joints)

    @classmethod
    def from_pose(cls, offsets: np.ndarray, rotations: np.ndarray, trans: np.ndarray, **kw) -> "SourceMotion":
        """From an SMPL-22 pose as a FitResult or MotionClip holds it: offsets 22 x 3, rotations
        T x 22 x 3 axis-angle (root first), trans T x 3 (the pelvis); the rest stands on z = 0."""
        offsets = np.asarray(offsets, dtype=np.float64)
        rest = np.zeros((22, 3))
        for j in range(1, 22):
            rest[j] = rest[PARENTS[j]] + offsets[j]
        rest[:, 2] -= rest[:, 2].min()
        return cls.from_local(rest, axis_angle_matrix(np.asarray(rotations, dtype=np.float64)),
                              np.asarray(trans, dtype=np.float64), **kw)

    @classmethod
    def from_local(cls, rest: np.ndarray, local: np.ndarray, pelvis: np.ndarray, world=None, **kw) -> "SourceMotion":
        """From an SMPL-22 armature's pose: rest joints 22 x 3 (armature space), local rotations
        T x 22 x 3 x 3 (the bones' basis, identity rest orientation), pelvis positions T x 3
        (armature space) and the armature object's 4 x 4 matrix (rigid)."""
        world = np.eye(4) if world is None else np.asarray(world, dtype=np.float64)
        W = world[:3, :3] / rigid_scale(world, "the source armature object")  # the object's rotation
        local = np.asarray(local, dtype=np.float64)
        rest = np.asarray(rest, dtype=np.float64)
        T = len(local)
        R = np.empty_like(local)
        p = np.empty((T, 22, 3))
        R[:, 0], p[:, 0] = local[:, 0], pelvis
        for j in range(1, 22):
            q = PARENTS[j]
            R[:, j] = R[:, q] @ local[:, j]
            p[:, j] = p[:, q] + R[:, q] @ (rest[j] - rest[q])
        joints = p @ world[:3, :3].T + world[:3, 3]
        return cls(joints=joints, rotations=W @ R @ W.T, rest=rest @ world[:3, :3].T + world[:3, 3],
                   rest_up=W[:, 2], **kw)


# ----------------------------------------------------------------------------------------------
# Bone maps


def _side_name(template: str, side: str) -> str:
    right = side == "right"
    return (template.replace("{L}", "R" if right else "L").replace("{l}", "r" if right else "l")
            .replace("{Left}", "Right" if right else "Left").replace("{left}", "right" if right else "left"))


def convention_map(convention: str) -> dict:
    """The full SMPL-22 map of one named convention (both sides), bone names as the convention
    writes them."""
    if convention not in CONVENTIONS:
        raise ValueError(f"unknown bone-name convention {convention!r}; expected one of {', '.join(CONVENTIONS)}")
    out = {}
    for joint, template in CONVENTIONS[convention].items():
        if joint.startswith("left_"):
            out[joint] = _side_name(template, "left")
            out["right_" + joint[5:]] = _side_name(template, "right")
        else:
            out[joint] = template
    return out


def _bare(name: str) -> str:
    """The bone name without a namespace ("mixamorig:Hips" -> "Hips")."""
    return name.rsplit(":", 1)[-1]


def _by_convention(names) -> tuple[dict, str]:
    bare = {_bare(n): n for n in names}
    best, best_name = {}, ""
    for convention in CONVENTIONS:
        found = {j: bare[b] for j, b in convention_map(convention).items() if b in bare}
        if len(found) > len(best):
            best, best_name = found, convention
    return best, best_name


def _side_and_core(name: str) -> tuple[str, str]:
    """("left" | "right" | "", the name's core in lower case without separators, digits or side)."""
    bare = _bare(name)
    for pattern, side in _SIDE_PATTERNS:
        flags = 0 if "(?=[A-Z])" in pattern else re.IGNORECASE
        if re.search(pattern, bare, flags):
            core = re.sub(pattern, "", bare, count=1, flags=flags)
            return side, re.sub(r"[^a-z]", "", core.lower())
    return "", re.sub(r"[^a-z]", "", bare.lower())


def _by_synonyms(names, heads: np.ndarray) -> dict:
    found = {}
    parsed = [_side_and_core(n) for n in names]
    for joint, synonyms in _SYNONYMS.items():
        sided = joint.startswith("left_")
        for side in (("left", "right") if sided else ("",)):
            key = ("right_" + joint[5:]) if side == "right" else joint
            for synonym in synonyms:  # the first synonym with a bone wins, the highest such bone
                hits = [i for i, (s, core) in enumerate(parsed) if s == side and core == synonym
                        and names[i] not in found.values()]
                if hits:
                    found[key] = names[max(hits, key=lambda i: heads[i, 2])]
                    break
    spine = [i for i, (s, core) in enumerate(parsed) if not s and core in ("spine", "chest", "upperchest", "back",
                                                                          "lowerback", "torso", "abdomen")]
    for joint, i in zip(("spine1", "spine2", "spine3"), _spread(sorted(spine, key=lambda i: heads[i, 2]), 3)):
        found[joint] = names[i]
    return found


def _spread(items: list, k: int) -> list:
    """k items spread evenly over the list (all of them when there are k or fewer)."""
    if len(items) <= k:
        return items
    return [items[int(round(x))] for x in np.linspace(0, len(items) - 1, k)]


def _children(skeleton: Skeleton) -> list:
    kids = [[] for _ in skeleton.names]
    for b, p in enumerate(skeleton.parents):
        if p >= 0:
            kids[p].append(b)
    return kids


def _subtree(kids, b) -> list:
    out, stack = [], [b]
    while stack:
        c = stack.pop()
        out.append(c)
        stack.extend(kids[c])
    return out


def _path_to(kids, start, key) -> list:
    """The chain from start down to the leaf below it (itself if a leaf) that key ranks highest."""
    leaves = [b for b in _subtree(kids, start) if not kids[b]]
    depth = {start: 0}
    for b in _subtree(kids, start):  # parents before their children
        for c in kids[b]:
            depth[c] = depth[b] + 1
    leaf = max(leaves, key=lambda b: (key(b), depth[b]))
    parents = {c: p for p, cs in enumerate(kids) for c in cs}
    path = [leaf]
    while path[-1] != start:
        path.append(parents[path[-1]])
    return path[::-1]


def _limb(chain: list, parts: tuple, upper: int, before: str = "") -> dict:
    """{part: bone} along a limb's chain (from the body outwards): parts[0] is chain[upper] and the
    others follow it one bone each (further bones, such as end bones, are left out); `before`
    names the bone in front of it (the collar)."""
    out = {part: chain[upper + k] for k, part in enumerate(parts) if upper + k < len(chain)}
    if before and upper > 0:
        out[before] = chain[upper - 1]
    return out


def _by_shape(skeleton: Skeleton) -> dict:
    """A map from the hierarchy alone: the hips are the bone below which two chains go down (the
    legs) and one goes up; the chest is where that chain branches into two sideways chains (the
    arms) and one up (neck, head). The toes say which way is forward, and so which side is left
    (Blender's -Y forward when there are no toes). Empty when the shape is not a humanoid's."""
    heads, tails, kids = skeleton.heads, skeleton.tails, _children(skeleton)
    height = np.ptp(np.concatenate([heads[:, 2], tails[:, 2]]))
    lowest = lambda i: -round(float(min(heads[i, 2], tails[i, 2])) / (0.01 * height))  # noqa: E731 (in 1% steps)
    for hips in range(len(skeleton.names)):
        down = [c for c in kids[hips] if min(tails[s, 2] for s in _subtree(kids, c)) < heads[hips, 2] - 0.3 * height]
        up = [c for c in kids[hips] if c not in down and max(heads[s, 2] for s in _subtree(kids, c)) > heads[hips, 2]]
        if len(down) < 2 or not up:
            continue
        length = lambda b: float(np.linalg.norm(tails[b] - heads[b]))  # noqa: E731
        legs = []
        for c in down[:2]:  # the thigh: the first long bone (a CMU-style hip joint bone is short)
            chain = [b for b in _path_to(kids, c, lowest) if length(b) > 1e-4]
            longest = max(length(b) for b in chain[:3])
            thigh = next(k for k, b in enumerate(chain) if length(b) > 0.6 * longest)
            legs.append(_limb(chain, ("hip", "knee", "ankle", "foot"), thigh))
        toes = [tails[leg["foot"]] - heads[leg["ankle"]] for leg in legs if "foot" in leg]
        forward = np.mean(toes, axis=0) if toes else np.array([0.0, -1.0, 0.0])
        forward[2] = 0.0
        left = np.cross([0.0, 0.0, 1.0], forward if np.linalg.norm(forward) > 1e-9 else [0.0, -1.0, 0.0])
        left /= np.linalg.norm(left)
        by_side = lambda limbs: sorted(limbs, key=lambda m: -heads[list(m.values())[-1]] @ left)  # noqa: E731
        found = {"pelvis": skeleton.names[hips]}
        for side, leg in zip(("left", "right"), by_side(legs)):
            found.update({f"{side}_{part}": skeleton.names[b] for part, b in leg.items()})
        spine = _path_to(kids, max(up, key=lambda c: len(_subtree(kids, c))), lambda i: heads[i, 2])
        chest = next((b for b in spine if len(kids[b]) >= 3), None)
        if chest is None:
            return found
        cut = spine.index(chest)
        for joint, b in zip(("spine1", "spine2", "spine3"), _spread(spine[:cut + 1], 3)):
            found[joint] = skeleton.names[b]
        for joint, b in zip(("neck", "head"), spine[cut + 1:cut + 3]):
            found[joint] = skeleton.names[b]
        arms = []
        for c in kids[chest]:
            if c in spine:
                continue
            chain = _path_to(kids, c, lambda i: abs(heads[i] @ left))
            hand = next((k for k, b in enumerate(chain) if len(kids[b]) >= 2), len(chain) - 1)  # fingers below
            chain = chain[:hand + 1]
            # the upper arm starts well off the body's midline; a collar starts near it
            upper = next((k for k, b in enumerate(chain) if abs((heads[b] - heads[chest]) @ left) > 0.06 * height), 0)
            arms.append(_limb(chain, ("shoulder", "elbow", "wrist"), upper, before="collar"))
        if len(arms) >= 2:
            arms = by_side(arms)
            for side, arm in zip(("left", "right"), (arms[0], arms[-1])):
                found.update({f"{side}_{part}": skeleton.names[b] for part, b in arm.items()})
        return found
    return {}


def propose_bone_map(skeleton: Skeleton) -> tuple[dict, str]:
    """A proposed map {SMPL joint: bone name} for the skeleton and how it was found: the name of
    the convention that matches most bones (CONVENTIONS), "names" (generic names with a side
    marker) or "shape" (the hierarchy). Joints the rig has no bone for are left out."""
    best, convention = _by_convention(skeleton.names)
    if all(j in best for j in REQUIRED_JOINTS):
        return best, convention
    generic = _by_synonyms(skeleton.names, skeleton.heads)
    if all(j in generic for j in REQUIRED_JOINTS):
        return generic, "names"
    return _by_shape(skeleton), "shape"


def check_bone_map(bone_map: dict, skeleton: Skeleton) -> dict:
    """The map checked against the skeleton; raises ValueError naming what is wrong: an unknown
    joint, a bone the rig does not have, a bone used twice, or a missing leg."""
    out = {}
    for joint, bone in bone_map.items():
        if not bone:
            continue
        if joint not in JOINT_NAMES:
            raise ValueError(f"bone map: {joint!r} is not an SMPL-22 joint (expected one of {', '.join(JOINT_NAMES)})")
        if bone not in skeleton.names:
            raise ValueError(f"bone map: {joint} -> {bone!r}, but the target has no bone of that name")
        if bone in out.values():
            raise ValueError(f"bone map: the bone {bone!r} is mapped twice")
        out[joint] = bone
    missing = [j for j in REQUIRED_JOINTS if j not in out]
    if missing:
        raise ValueError(f"bone map: no bone for {', '.join(missing)}; the pelvis and both legs (hip, knee, ankle) "
                         "are needed to move the character over the ground")
    return out


def save_bone_map(path: str, bone_map: dict, rig: str = "") -> None:
    """Writes a bone-map preset (JSON: format, version, rig, map)."""
    with open(path, "w") as f:
        json.dump({"format": BONE_MAP_FORMAT, "version": BONE_MAP_VERSION, "rig": rig,
                   "map": {j: bone_map[j] for j in JOINT_NAMES if bone_map.get(j)}}, f, indent=1)
        f.write("\n")


def load_bone_map(path: str) -> dict:
    """A bone-map preset written by save_bone_map. Raises ValueError for another file."""
    try:
        with open(path) as f:
            data = json.load(f)
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not a bone-map preset (not JSON: {e})") from None
    if not isinstance(data, dict) or data.get("format") != BONE_MAP_FORMAT:
        raise ValueError(f"{path}: not a bone-map preset (its 'format' is not {BONE_MAP_FORMAT!r})")
    if data.get("version") != BONE_MAP_VERSION:
        raise ValueError(f"{path}: bone-map version {data.get('version')!r}; this GraMMaR reads {BONE_MAP_VERSION}")
    mapping = data.get("map")
    if not isinstance(mapping, dict) or not all(isinstance(v, str) for v in mapping.values()):
        raise ValueError(f"{path}: 'map' must be an object of joint names to bone names")
    unknown = [j for j in mapping if j not in JOINT_NAMES]
    if unknown:
        raise ValueError(f"{path}: 'map' has {', '.join(map(repr, unknown))}, which are not SMPL-22 joints")
    return dict(mapping)


# ----------------------------------------------------------------------------------------------
# Rotations


def axis_angle_matrix(v: np.ndarray) -> np.ndarray:
    """Rotation matrices (... x 3 x 3) of axis-angle vectors (... x 3)."""
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    axis = v / np.where(angle > 1e-12, angle, 1.0)
    return quaternion_matrix(np.concatenate([np.cos(angle / 2), axis * np.sin(angle / 2)], axis=-1))


def quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (... x 3 x 3) of unit quaternions (... x 4, w x y z)."""
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def matrix_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (... x 4, w x y z, w >= 0) of rotation matrices (... x 3 x 3)."""
    m = R.reshape(-1, 3, 3)
    t = np.einsum("nii->n", m)
    cand = np.stack([np.stack([1 + t, m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]], -1),
                     np.stack([m[:, 2, 1] - m[:, 1, 2], 1 + 2 * m[:, 0, 0] - t, m[:, 0, 1] + m[:, 1, 0],
                               m[:, 0, 2] + m[:, 2, 0]], -1),
                     np.stack([m[:, 0, 2] - m[:, 2, 0], m[:, 0, 1] + m[:, 1, 0], 1 + 2 * m[:, 1, 1] - t,
                               m[:, 1, 2] + m[:, 2, 1]], -1),
                     np.stack([m[:, 1, 0] - m[:, 0, 1], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1],
                               1 + 2 * m[:, 2, 2] - t], -1)], 1)  # n x 4 candidates x 4
    diag = np.stack([t, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], -1)
    q = cand[np.arange(len(m)), np.argmax(diag, axis=1)]  # the best-conditioned (Shepperd)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(R.shape[:-2] + (4,))


def short_way(q: np.ndarray) -> np.ndarray:
    """q (T x ... x 4) with each quaternion on the side of the one before it along the first axis,
    so that interpolating between keys never turns the long way round (in place; returned)."""
    flips = np.cumsum(np.einsum("t...i,t...i->t...", q[1:], q[:-1]) < 0, axis=0) % 2
    q[1:][flips == 1] *= -1
    return q


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotations (... x 3 x 3) taking directions a to b (... x 3)."""
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    axis = np.cross(a, b)
    c = np.einsum("...i,...i->...", a, b)
    s = np.linalg.norm(axis, axis=-1)
    # opposite directions: half a turn about any axis perpendicular to a
    helper = np.where(np.abs(a[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    perp = np.cross(a, helper)
    axis = np.where((s < 1e-9)[..., None] & (c < 0)[..., None], perp / np.linalg.norm(perp, axis=-1, keepdims=True),
                    axis / np.maximum(s, 1e-12)[..., None])
    angle = np.arctan2(s, c)
    K = np.zeros(axis.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -axis[..., 2], axis[..., 1], -axis[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    sa, ca = np.sin(angle)[..., None, None], np.cos(angle)[..., None, None]
    return np.eye(3) + sa * K + (1 - ca) * K @ K


def _body_frame(left: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Columns: the body's left, up x left (the body's back) and up, orthonormal, up exact; only
    ever compared with another body's frame built the same way."""
    z = up / np.linalg.norm(up)
    x = left - z * (left @ z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


# ----------------------------------------------------------------------------------------------
# The transfer


@dataclasses.dataclass
class TargetMotion:
    """A pose per frame for the target: bones (the keyed bones: the mapped ones and some between
    them, see _to_basis; hierarchy order),
    rotations T x len(bones) x 4 basis quaternions (w x y z, each on the side of the one before),
    root (the bone whose basis location is keyed) and location T x 3; pose T x len(bones) x 4 x 4
    the bones' armature-space pose matrices (PoseBone.matrix) those keys give; at_rest: the unmapped
    bones between the root and mapped bones, whose basis the transfer takes as the identity; joints
    T x 22 x 3 where the mapped bones' heads go (world, NaN for joints without a bone); scale: the
    target's leg length over the source's; locked: T x 2 (left, right) whether a foot lock held."""
    bones: tuple
    rotations: np.ndarray
    root: str
    location: np.ndarray
    pose: np.ndarray
    at_rest: tuple
    joints: np.ndarray
    scale: float
    locked: np.ndarray


def leg_length(point) -> float:
    """Mean over both legs of hip-knee plus knee-ankle; point(joint name) gives a joint's position."""
    total = 0.0
    for side in ("left", "right"):
        h, k, a = (point(f"{side}_{j}") for j in ("hip", "knee", "ankle"))
        total += np.linalg.norm(k - h) + np.linalg.norm(a - k)
    return total / 2


def _rest_alignment(source: SourceMotion, target: Skeleton, bone_map: dict, t_heads: np.ndarray) -> dict:
    """Per mapped joint, the rotation A taking the target bone's world rest orientation to where
    the bone stands in the source's rest pose: the two bodies' frames aligned (left from the hips,
    up from each armature's rest), then each limb turned onto the source's limb direction."""
    mapped = lambda j: t_heads[target.index(bone_map[j])]  # noqa: E731
    s_rest = source.rest
    J = JOINT_NAMES.index
    G = _body_frame(s_rest[J("left_hip")] - s_rest[J("right_hip")], source.rest_up) @ \
        _body_frame(mapped("left_hip") - mapped("right_hip"), target.world[:3, :3] @ np.array([0.0, 0.0, 1.0])).T
    out = {}
    for joint in JOINT_NAMES:  # parents first
        if joint not in bone_map:
            continue
        b, j, child = target.index(bone_map[joint]), J(joint), _LIMB_CHILD.get(joint)
        if child is not None and child in bone_map and np.linalg.norm(mapped(child) - t_heads[b]) > 1e-6:
            out[joint] = rotation_between(G @ (mapped(child) - t_heads[b]), s_rest[J(child)] - s_rest[j]) @ G
        else:  # a leaf (toe, head, hand) keeps its rest pose against its parent's bone
            out[joint] = out.get(JOINT_NAMES[PARENTS[j]], G)
    return out


def transfer(source: SourceMotion, target: Skeleton, bone_map: dict, foot_lock: bool = True) -> TargetMotion:
    """The source's motion on the target (see TargetMotion). Each mapped bone takes the world
    rotation its joint made from the source's rest, after the rest poses are aligned; unmapped
    bones keep their rest pose relative to their parents; the hips follow the source's scaled by
    leg length about where the motion starts, on the same ground. With foot_lock the legs are then
    solved by two-bone IK so that each ankle follows the source's (scaled), held still where the
    source's ankle or toe contact curve says the foot is planted."""
    bone_map = check_bone_map(bone_map, target)
    _check_target(target, bone_map)
    T, N = source.num_frames, len(target.names)
    W = target.world[:3, :3] / rigid_scale(target.world, "the target armature object")  # the object's rotation
    t_heads = target.world_points(target.heads)
    Rrest = target.rest[:, :3, :3] / np.linalg.norm(target.rest[:, :3, :3], axis=1, keepdims=True)
    J, B = JOINT_NAMES.index, target.index
    t_point = lambda j: t_heads[B(bone_map[j])]  # noqa: E731
    scale = leg_length(t_point) / leg_length(lambda j: source.rest[J(j)])

    # world orientations: each bone turns with the joint that owns it (_owners), as its rest stands
    # against that joint's bone; bones no joint owns keep their rest pose against their parents
    align = _rest_alignment(source, target, bone_map, t_heads)
    world_rest = W @ Rrest  # N x 3 x 3
    posed = np.empty((T, N, 3, 3))
    owner = _owners(target, bone_map)
    for b in range(N):
        p = target.parents[b]
        if owner[b] is not None:
            j = owner[b]
            posed[:, b] = source.rotations[:, J(j)] @ align[j] @ world_rest[b]
        elif p >= 0:
            posed[:, b] = posed[:, p] @ world_rest[p].T @ world_rest[b]
        else:
            posed[:, b] = world_rest[b]

    n, d = source.ground[:3], source.ground[3]
    start = source.joints[0, 0] - (source.joints[0, 0] @ n + d) * n  # the pelvis's foot point at frame 0
    s_mid = 0.5 * (source.joints[:, J("left_hip")] + source.joints[:, J("right_hip")])
    t_mid_rest = 0.5 * (t_point("left_hip") + t_point("right_hip"))
    lift = _ankle_height(target, bone_map, t_heads, n) - scale * _ankle_height_source(source, n)
    place = lambda p: start + scale * (p - start) + lift * n  # noqa: E731 (source world -> target world)
    heads = _forward(target, posed, world_rest, t_heads, B(bone_map["pelvis"]), place(s_mid), t_mid_rest)
    locked = np.zeros((T, 2), dtype=bool)
    if foot_lock:
        for k, side in enumerate(("left", "right")):
            locked[:, k] = _lock_leg(source, target, bone_map, posed, heads, place, side)
        heads = _forward(target, posed, world_rest, t_heads, B(bone_map["pelvis"]), place(s_mid), t_mid_rest)
    return _to_basis(target, bone_map, owner, posed, heads, world_rest, W, scale, locked)


def _check_target(target: Skeleton, bone_map: dict) -> None:
    """ValueError for a map the transfer cannot move: bones outside the pelvis bone's subtree,
    legs of no length, hips on top of each other."""
    root = target.index(bone_map["pelvis"])
    outside = [b for j, b in bone_map.items() if j != "pelvis" and not _descends(target, target.index(b), root)]
    if outside:
        raise ValueError(f"bone map: {', '.join(outside)} do not hang from the pelvis bone {bone_map['pelvis']!r}, "
                         "which carries the motion; map the pelvis to the bone the legs and spine hang from")
    heads = target.world_points(target.heads)
    at = lambda j: heads[target.index(bone_map[j])]  # noqa: E731
    if leg_length(at) < 1e-4:
        raise ValueError("bone map: the legs have no length (hip, knee and ankle bones start at the same point)")
    if np.linalg.norm(at("left_hip") - at("right_hip")) < 1e-4:
        raise ValueError(f"bone map: the left and right hip bones ({bone_map['left_hip']}, {bone_map['right_hip']}) "
                         "start at the same point")


def _owners(target: Skeleton, bone_map: dict) -> list:
    """The joint whose rotation each bone takes: its own for a mapped bone; for an unmapped bone
    below a mapped one, the joint that is the SMPL parent of every nearest mapped bone below it
    (a rig's extra bones between the hips and the thighs turn with the pelvis), else that of its
    parent; None for the bones above the map and those it leaves alone."""
    joint_of = {target.index(b): j for j, b in bone_map.items()}
    kids = _children(target)
    owner = [None] * len(target.names)
    for b in range(len(target.names)):
        p = target.parents[b]
        if b in joint_of:
            owner[b] = joint_of[b]
            continue
        if p < 0 or owner[p] is None:
            continue
        nearest, stack = set(), list(kids[b])
        while stack:
            c = stack.pop()
            if c in joint_of:
                nearest.add(JOINT_NAMES[PARENTS[JOINT_NAMES.index(joint_of[c])]] if joint_of[c] != "pelvis" else None)
            else:
                stack.extend(kids[c])
        claimed = nearest.pop() if len(nearest) == 1 else None
        owner[b] = claimed if claimed in bone_map else owner[p]
    return owner


def _ankle_height(target, bone_map, t_heads, n) -> float:
    """How high the target's ankles stand over its soles at rest (the lowest point of the feet)."""
    out = []
    for side in ("left", "right"):
        a = target.index(bone_map[f"{side}_ankle"])
        foot = [a] + [c for c in range(len(target.names)) if _descends(target, c, a)]
        sole = min(min(t_heads[c] @ n, target.world_points(target.tails[c]) @ n) for c in foot)
        out.append(t_heads[a] @ n - sole)
    return float(np.mean(out))


TOE_CLEARANCE = 0.02  # m: the fit's toe joint stands this high over the floor when planted


def _ankle_height_source(source, n) -> float:
    r = source.rest
    J = JOINT_NAMES.index
    return float(np.mean([r[J(f"{s}_ankle")] @ n - r[J(f"{s}_foot")] @ n for s in ("left", "right")])) + TOE_CLEARANCE


def _descends(target, c, a) -> bool:
    p = target.parents[c]
    while p >= 0:
        if p == a:
            return True
        p = target.parents[p]
    return False


def _forward(target, posed, world_rest, t_heads, root, mid_goal, t_mid_rest) -> np.ndarray:
    """World heads T x N x 3 of the posed bones, the root placed so that the middle of the hips
    (t_mid_rest at rest) goes to mid_goal (T x 3)."""
    T, N = posed.shape[:2]
    heads = np.empty((T, N, 3))
    offset = world_rest[root].T @ (t_mid_rest - t_heads[root])  # hips middle in the root bone's frame
    for b in range(N):
        p = target.parents[b]
        if b == root:
            heads[:, b] = mid_goal - posed[:, b] @ offset
        elif p >= 0:
            heads[:, b] = heads[:, p] + posed[:, p] @ (world_rest[p].T @ (t_heads[b] - t_heads[p]))
        else:
            heads[:, b] = t_heads[b]
    # bones above the root (e.g. a rig's master bone) stay put; those below it were placed above
    return heads


def _segments(mask: np.ndarray) -> list:
    """(start, end) of each run of True (end exclusive)."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[0::2], edges[1::2]))


def _pinned(points: np.ndarray, mask: np.ndarray, n: np.ndarray) -> np.ndarray:
    """points (T x 3) held still along the ground (heights kept) in each run of mask, at the run's
    mean, the hold fading in and out over LOCK_BLEND_FRAMES frames on each side."""
    T = len(points)
    shift = np.zeros((T, 3))
    weight = np.zeros(T)
    for a, b in _segments(mask):
        delta = points[a:b].mean(axis=0) - points[a:b]
        delta -= np.outer(delta @ n, n)
        shift[a:b], weight[a:b] = delta, 1.0
        edge_a, edge_b = delta[0], delta[-1]
        for k in range(1, LOCK_BLEND_FRAMES + 1):
            w = 1.0 - k / (LOCK_BLEND_FRAMES + 1)
            for f, e in ((a - k, edge_a), (b - 1 + k, edge_b)):
                if 0 <= f < T and w > weight[f]:
                    shift[f], weight[f] = w * e, w
    return points + shift


def _lock_leg(source, target, bone_map, posed, heads, place, side) -> np.ndarray:
    """Solves one leg's thigh and shin (world orientations in posed) so the ankle reaches the
    source's ankle placed on the target, held still in the frames of ground contact. Returns the
    frames where a lock held."""
    J, B = JOINT_NAMES.index, target.index
    n = source.ground[:3]
    ankle_goal = place(source.joints[:, J(f"{side}_ankle")])
    locked = np.zeros(source.num_frames, dtype=bool)
    if source.contacts is not None:
        ankle_on = source.contacts[:, CONTACT_JOINTS.index(f"{side}_ankle")] >= CONTACT_THRESHOLD
        toe_on = source.contacts[:, CONTACT_JOINTS.index(f"{side}_foot")] >= CONTACT_THRESHOLD
        heel_only = ankle_on & ~toe_on if f"{side}_foot" in bone_map else ankle_on
        ankle_goal = _pinned(ankle_goal, heel_only, n)
        if f"{side}_foot" in bone_map:  # a planted toe holds the ankle where the foot turns about it
            foot = heads[:, B(bone_map[f"{side}_foot"])] - heads[:, B(bone_map[f"{side}_ankle"])]
            toe_goal = _pinned(ankle_goal + foot, toe_on, n)
            ankle_goal = toe_goal - foot
        locked = ankle_on | toe_on if f"{side}_foot" in bone_map else ankle_on
    hip, knee, ankle = (B(bone_map[f"{side}_{j}"]) for j in ("hip", "knee", "ankle"))
    H, K, A = heads[:, hip], heads[:, knee], heads[:, ankle]
    l1 = np.linalg.norm(K[0] - H[0])
    l2 = np.linalg.norm(A[0] - K[0])
    reach = ankle_goal - H
    dist = np.clip(np.linalg.norm(reach, axis=1), abs(l1 - l2) + 1e-6, (l1 + l2) * (1 - 1e-6))
    u = reach / np.maximum(np.linalg.norm(reach, axis=1, keepdims=True), 1e-12)
    bend = K - H - u * np.einsum("ti,ti->t", K - H, u)[:, None]  # the knee's side of the hip-ankle line
    straight = np.linalg.norm(bend, axis=1) < 1e-3 * l1  # a straight leg: the knee bends forward
    if straight.any():
        s_rest = source.rest
        forward = np.cross(s_rest[J("left_hip")] - s_rest[J("right_hip")], source.rest_up)
        forward = place(source.rotations[:, 0] @ forward) - place(np.zeros(3))
        bend[straight] = (forward - u * np.einsum("ti,ti->t", forward, u)[:, None])[straight]
    bend /= np.maximum(np.linalg.norm(bend, axis=1, keepdims=True), 1e-12)
    along = (l1 ** 2 - l2 ** 2 + dist ** 2) / (2 * dist)
    new_k = H + u * along[:, None] + bend * np.sqrt(np.maximum(l1 ** 2 - along ** 2, 0.0))[:, None]
    new_a = H + u * dist[:, None]
    turn_thigh = rotation_between(K - H, new_k - H)
    foot_world = posed[:, ankle].copy()  # the foot keeps its world orientation
    chain = [b for b in range(len(target.names)) if b == hip or _descends(target, b, hip)]
    for b in chain:
        posed[:, b] = turn_thigh @ posed[:, b]
    turned_a = H + np.einsum("tij,tj->ti", turn_thigh, A - H)
    turn_shin = rotation_between(turned_a - new_k, new_a - new_k)
    for b in chain:
        if b == knee or _descends(target, b, knee):
            posed[:, b] = turn_shin @ posed[:, b]
    below_ankle = [b for b in chain if b == ankle or _descends(target, b, ankle)]
    undo = foot_world @ np.swapaxes(posed[:, ankle], 1, 2)
    for b in below_ankle:
        posed[:, b] = undo @ posed[:, b]
    return locked


def _to_basis(target, bone_map, owner, posed, heads, world_rest, W, scale, locked) -> TargetMotion:
    """Basis quaternions of the keyed bones (the mapped ones, and the unmapped ones that turn with
    another joint than their parent, or hang from a constrained bone) and the root's basis
    location, from their world orientations (posed) and heads; the others are at rest."""
    B = target.index
    root = B(bone_map["pelvis"])
    mapped = {B(b) for b in bone_map.values()}
    keyed = [b for b in range(len(target.names)) if b in mapped or (
        owner[b] is not None and not target.constrained[b]
        and (owner[b] != owner[target.parents[b]] or target.constrained[target.parents[b]]))]
    T = len(posed)
    local = np.empty((T, len(keyed), 3, 3))
    for k, b in enumerate(keyed):
        p = target.parents[b]
        if b == root or p < 0:  # the root's parent is not posed: its rest stands in for its pose
            parent_pose = parent_rest = world_rest[p] if p >= 0 else W
        else:
            parent_pose, parent_rest = posed[:, p], world_rest[p]
        local[:, k] = world_rest[b].T @ parent_rest @ np.swapaxes(parent_pose, -1, -2) @ posed[:, b]
    q = short_way(matrix_quaternion(local))
    inv = np.linalg.inv(target.world)
    pose = np.tile(np.eye(4), (T, len(keyed), 1, 1))
    pose[..., :3, :3] = W.T @ posed[:, keyed]
    pose[..., :3, 3] = heads[:, keyed] @ inv[:3, :3].T + inv[:3, 3]
    # the root's basis location: its head's move from rest, in the rest bone's axes, armature units
    Rr = target.rest[root, :3, :3]
    location = (pose[:, keyed.index(root), :3, 3] - target.heads[root]) @ Rr
    between = [b for b in range(len(target.names)) if b not in keyed and _descends(target, b, root)
               and any(_descends(target, m, b) for m in keyed) and not target.constrained[b]]
    joints = np.full((T, 22, 3), np.nan)
    for j, bone in bone_map.items():
        joints[:, JOINT_NAMES.index(j)] = heads[:, B(bone)]
    return TargetMotion(bones=tuple(target.names[b] for b in keyed), rotations=q, root=target.names[root],
                        location=location, pose=pose, at_rest=tuple(target.names[b] for b in between),
                        joints=joints, scale=float(scale), locked=locked)


# ----------------------------------------------------------------------------------------------
# Measures


def retarget_error(source_joints: np.ndarray, target_joints: np.ndarray, source_leg: float,
                   target_leg: float) -> dict:
    """The retarget error of feet (ankles), hands (wrists) and head: each joint's position relative to
    the middle of the hips, in units of leg length, target against source, mean over frames and
    sides, in per cent of leg length. Joints are T x 22 x 3 (NaN where the target has no bone)."""
    J = JOINT_NAMES.index

    def relative(joints, leg):
        mid = 0.5 * (joints[:, J("left_hip")] + joints[:, J("right_hip")])
        return (joints - mid[:, None]) / leg

    diff = np.linalg.norm(relative(target_joints, target_leg) - relative(source_joints, source_leg), axis=2) * 100
    out = {}
    for part, joints in (("feet", ("left_ankle", "right_ankle")), ("toes", ("left_foot", "right_foot")),
                         ("hands", ("left_wrist", "right_wrist")), ("head", ("head",))):
        values = diff[:, [J(j) for j in joints]]
        out[part] = float(np.nanmean(values)) if np.isfinite(values).any() else None
    return out


def foot_sliding_cm_s(joints: np.ndarray, planted: np.ndarray, ground: np.ndarray, fps: float) -> float | None:
    """Mean speed along the ground (cm/s) of the toes (joints T x 22 x 3; the toe joints, or the
    ankles where a toe is NaN) in the frames planted (T x 2: left, right) says they are down, as
    RESULTS.md's skating; None when they never are."""
    if len(joints) < 2:
        return None
    n = np.asarray(ground[:3], dtype=np.float64)
    n = n / np.linalg.norm(n)
    speeds = []
    for k, side in enumerate(("left", "right")):
        toe = joints[:, JOINT_NAMES.index(f"{side}_foot")]
        if not np.isfinite(toe).all():
            toe = joints[:, JOINT_NAMES.index(f"{side}_ankle")]
        v = np.gradient(toe, axis=0) * fps
        v -= np.outer(v @ n, n)
        speeds.append(np.linalg.norm(v, axis=1)[planted[:, k]] * 100)
    speeds = np.concatenate(speeds)
    return float(speeds.mean()) if len(speeds) else None
