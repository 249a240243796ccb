"""The sample humanoid: an edit-bone table (name, parent, head, tail, roll) and nothing else.

Pure data, no bpy and no imports of the extension: the Blender builder
(`demoblend_addon/sample_rig.py`, behind *Add → Armature → DemoBlend Humanoid*) turns it
into an armature, and the solver's tests, the benchmarks and the synthetic performer
(`sample_rigs/performer.py`) turn it into a `solver.Skeleton` with
`solver.skeleton_from_bone_table(*bone_table())`, so every side shares one definition. It
lives in the core (not in `sample_rigs/`) because the core builds the rig: the sample
folder imports the core, never the other way round.

The character is 1.75 m tall, stands on the origin with Z up, faces -Y (Blender's front
view looks at its face) and is in a T-pose: its left arm (".L") points along +X.
"""

import math

HEIGHT = 1.75

# (name, parent, head, tail, roll) for the left side and the centre line; the right side
# is mirrored over X (x and roll negated). Units: metres, radians.
_CENTRE = [
    ("hips", None, (0.0, 0.0, 0.95), (0.0, 0.0, 1.05), 0.0),
    ("spine_01", "hips", (0.0, 0.0, 1.05), (0.0, 0.005, 1.17), 0.0),
    ("spine_02", "spine_01", (0.0, 0.005, 1.17), (0.0, 0.01, 1.29), 0.0),
    ("spine_03", "spine_02", (0.0, 0.01, 1.29), (0.0, 0.0, 1.43), 0.0),
    ("neck", "spine_03", (0.0, 0.0, 1.43), (0.0, -0.01, 1.54), 0.0),
    ("head", "neck", (0.0, -0.01, 1.54), (0.0, -0.01, HEIGHT), 0.0),
]

_SHOULDER_Z = 1.42
_LEFT = [
    ("clavicle", "spine_03", (0.02, -0.02, 1.40), (0.17, 0.0, _SHOULDER_Z), 0.0),
    ("upper_arm", "clavicle", (0.17, 0.0, _SHOULDER_Z), (0.45, 0.0, _SHOULDER_Z), 0.0),
    ("forearm", "upper_arm", (0.45, 0.0, _SHOULDER_Z), (0.71, 0.0, _SHOULDER_Z), 0.0),
    ("hand", "forearm", (0.71, 0.0, _SHOULDER_Z), (0.79, 0.0, _SHOULDER_Z), 0.0),
    ("thigh", "hips", (0.09, 0.0, 0.95), (0.09, -0.01, 0.52), 0.0),
    ("shin", "thigh", (0.09, -0.01, 0.52), (0.09, 0.01, 0.09), 0.0),
    ("foot", "shin", (0.09, 0.01, 0.09), (0.09, -0.12, 0.02), 0.0),
    ("toe", "foot", (0.09, -0.12, 0.02), (0.09, -0.19, 0.02), 0.0),
]

# Fingers: (name, knuckle (x, y, z), direction, phalanx lengths, roll). Thumb points forward
# and out, with a roll so its flexion axis matches the others' when it curls.
_FINGERS = [
    ("thumb", (0.735, -0.025, 1.405), (0.6, -0.8, -0.05), (0.035, 0.03, 0.025), -0.9),
    ("index", (0.795, -0.03, 1.42), (1.0, -0.05, 0.0), (0.04, 0.025, 0.02), 0.0),
    ("middle", (0.80, -0.01, 1.42), (1.0, 0.0, 0.0), (0.045, 0.028, 0.022), 0.0),
    ("ring", (0.795, 0.01, 1.42), (1.0, 0.04, 0.0), (0.04, 0.026, 0.02), 0.0),
    ("pinky", (0.785, 0.028, 1.415), (1.0, 0.1, 0.0), (0.032, 0.02, 0.018), 0.0),
]


def _finger_bones():
    bones = []
    for finger, knuckle, direction, lengths, roll in _FINGERS:
        norm = math.sqrt(sum(c * c for c in direction))
        d = tuple(c / norm for c in direction)
        head = knuckle
        parent = "hand"
        for k, length in enumerate(lengths, start=1):
            tail = tuple(h + length * c for h, c in zip(head, d))
            name = f"{finger}_{k:02d}"
            bones.append((name, parent, head, tail, roll))
            parent, head = name, tail
    return bones


def _mirror(entry, side):
    name, parent, head, tail, roll = entry
    sided = lambda n: None if n is None else (n if n in _CENTRE_NAMES else f"{n}.{side}")
    if side == "R":
        head = (-head[0], head[1], head[2])
        tail = (-tail[0], tail[1], tail[2])
        roll = -roll
    return (f"{name}.{side}", sided(parent), head, tail, roll)


_CENTRE_NAMES = {e[0] for e in _CENTRE}


def bones():
    """Every bone as (name, parent name or None, head, tail, roll), parents first."""
    out = list(_CENTRE)
    for side in ("L", "R"):
        out += [_mirror(e, side) for e in _LEFT]
        out += [_mirror(e, side) for e in _finger_bones()]
    return out


# Bones whose head sits on their parent's tail (Blender "connected"): the arm chain and the
# phalanges; the clavicles, legs and the hips' children start where the anatomy says.
CONNECTED = {"spine_01", "spine_02", "spine_03", "neck", "head"} | {
    f"{n}.{s}" for s in "LR" for n in ("upper_arm", "forearm", "hand", "shin", "foot", "toe")
} | {f"{f[0]}_{k:02d}.{s}" for s in "LR" for f in _FINGERS for k in (2, 3)}


def bone_table():
    """(names, parent indices, heads, tails, rolls) for `solver.skeleton_from_bone_table`."""
    entries = bones()
    names = [e[0] for e in entries]
    index = {n: i for i, n in enumerate(names)}
    parents = [-1 if e[1] is None else index[e[1]] for e in entries]
    return names, parents, [e[2] for e in entries], [e[3] for e in entries], [e[4] for e in entries]


# The rig's roles (DESIGN.md §4) under its own names: the sample rig's bone map.
BONE_MAP = {
    "root": "hips",
    "spine": ["spine_01", "spine_02", "spine_03"],
    "neck": "neck",
    "head": "head",
    **{f"{role}.{s}": f"{role}.{s}" for s in "LR" for role in ("clavicle", "upper_arm", "forearm", "hand")},
    **{f"{role}.{s}": f"{role}.{s}" for s in "LR" for role in ("thigh", "shin", "foot")},
    **{f"{f[0]}_{k:02d}.{s}": f"{f[0]}_{k:02d}.{s}" for s in "LR" for f in _FINGERS for k in (1, 2, 3)},
}
