"""The sample humanoid's bone table reshaped into the rigs animators bring: pure data for tests.

`unreal_style`: Unreal mannequin names, a ``root`` bone on the ground above ``pelvis`` and
twist helpers (``upperarm_twist_01_l`` under the upper arm, ``lowerarm_twist_01_l`` under
the forearm, half way along), uniformly scaled. `split_limbs`: Rigify's way, the upper
arm and forearm each cut into two collinear segments (``upper_arm.L`` + ``upper_arm.L.001``),
under a ``root`` bone. Each is a list of (name, parent, head, tail, roll) like
`humanoid.bones()`; `bone_map` gives the map a detection should find.
"""

from demoblend_addon import humanoid

_UE_CENTRE = {"hips": "pelvis", "spine_01": "spine_01", "spine_02": "spine_02", "spine_03": "spine_03",
              "neck": "neck_01", "head": "head"}
_UE_SIDED = {"clavicle": "clavicle", "upper_arm": "upperarm", "forearm": "lowerarm", "hand": "hand",
             "thigh": "thigh", "shin": "calf", "foot": "foot", "toe": "ball"}


def _ue_name(name):
    if name in _UE_CENTRE:
        return _UE_CENTRE[name]
    base, _, side = name.rpartition(".")
    s = side.lower()
    if base in _UE_SIDED:
        return f"{_UE_SIDED[base]}_{s}"
    finger, _, k = base.rpartition("_")
    return f"{finger}_{k}_{s}"


def _scaled(point, scale):
    return tuple(scale * c for c in point)


def _mid(a, b, t=0.5):
    return tuple(x + t * (y - x) for x, y in zip(a, b))


def unreal_style(scale=1.1):
    """(bones, bone map): the sample humanoid as an Unreal-style rig, `scale` times its size."""
    table = {name: (parent, head, tail, roll) for name, parent, head, tail, roll in humanoid.bones()}
    out = [("root", None, (0.0, 0.0, 0.0), (0.0, 0.25 * scale, 0.0), 0.0)]
    for name, (parent, head, tail, roll) in table.items():
        ue_parent = "root" if parent is None else _ue_name(parent)
        out.append((_ue_name(name), ue_parent, _scaled(head, scale), _scaled(tail, scale), roll))
    for side in "LR":
        for role, twist in (("upper_arm", "upperarm_twist_01"), ("forearm", "lowerarm_twist_01")):
            _parent, head, tail, roll = table[f"{role}.{side}"]
            head, tail = _scaled(head, scale), _scaled(tail, scale)
            out.append((f"{twist}_{side.lower()}", _ue_name(f"{role}.{side}"), _mid(head, tail),
                        _mid(head, tail, 0.75), roll))
    bone_map = _renamed_map(_ue_name)
    return out, bone_map


def split_limbs():
    """(bones, bone map): the sample humanoid under a ``root`` bone, each upper arm and
    forearm cut into two collinear segments (the second named ``<bone>.001``)."""
    out = [("root", None, (0.0, 0.0, 0.0), (0.0, 0.25, 0.0), 0.0)]
    splits = {f"{role}.{s}" for s in "LR" for role in ("upper_arm", "forearm")}
    for name, parent, head, tail, roll in humanoid.bones():
        if parent is None:
            parent = "root"
        elif parent in splits:
            parent = f"{parent}.001"
        if name in splits:
            middle = _mid(head, tail)
            out.append((name, parent, head, middle, roll))
            out.append((f"{name}.001", name, middle, tail, roll))
        else:
            out.append((name, parent, head, tail, roll))
    return out, dict(humanoid.BONE_MAP)


def _renamed_map(rename):
    out = {}
    for role, bone in humanoid.BONE_MAP.items():
        out[role] = [rename(b) for b in bone] if isinstance(bone, list) else rename(bone)
    return out


def table(bones):
    """(names, parent indices, heads, tails, rolls) for `solver.skeleton_from_bone_table`."""
    names = [b[0] for b in bones]
    index = {n: i for i, n in enumerate(names)}
    return (names, [-1 if b[1] is None else index[b[1]] for b in bones], [b[2] for b in bones],
            [b[3] for b in bones], [b[4] for b in bones])


# The sample rig's bone names -> Mixamo's (files prefix them with 'mixamorig:').
MIXAMO_NAMES = {"hips": "Hips", "spine_01": "Spine", "spine_02": "Spine1", "spine_03": "Spine2", "neck": "Neck",
                "head": "Head"}
for _s, _side in (("L", "Left"), ("R", "Right")):
    MIXAMO_NAMES.update({f"clavicle.{_s}": f"{_side}Shoulder", f"upper_arm.{_s}": f"{_side}Arm",
                         f"forearm.{_s}": f"{_side}ForeArm", f"hand.{_s}": f"{_side}Hand",
                         f"thigh.{_s}": f"{_side}UpLeg", f"shin.{_s}": f"{_side}Leg", f"foot.{_s}": f"{_side}Foot",
                         f"toe.{_s}": f"{_side}ToeBase"})
    for _f in ("thumb", "index", "middle", "ring", "pinky"):
        for _k in (1, 2, 3):
            MIXAMO_NAMES[f"{_f}_{_k:02d}.{_s}"] = f"{_side}Hand{_f.capitalize()}{_k}"
