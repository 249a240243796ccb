"""Humanoid rigs of the common namings as bone tables, for the rig-profile tests (no bpy).

Each rig is written out by hand the way its tool names and parents the bones (Mixamo,
the UE4 and UE5 mannequins, CMU BVH, Perception Neuron), then laid out on one simple body
(1.75 m, Z up, facing -Y) so the Blender tests can build real armatures from the same
tables: `bone_table(spec, arm_angle_deg)` -> [(name, parent, head, tail)], parents first.
"""

import math

# -- the namings ----------------------------------------------------------------------------


def mixamo(prefix="mixamorig:"):
    p = prefix

    def side(s):
        n = "Left" if s == "L" else "Right"
        return {
            "clavicle": f"{p}{n}Shoulder", "upper_arm": [f"{p}{n}Arm"], "forearm": [f"{p}{n}ForeArm"],
            "hand": f"{p}{n}Hand",
            "fingers": {f: [f"{p}{n}Hand{f.capitalize()}{k}" for k in (1, 2, 3, 4)]
                        for f in ("thumb", "index", "middle", "ring", "pinky")},
            "leg": [f"{p}{n}UpLeg", f"{p}{n}Leg", f"{p}{n}Foot", f"{p}{n}ToeBase", f"{p}{n}Toe_End"],
        }

    return {"top": [], "root": f"{p}Hips", "spine": [f"{p}Spine", f"{p}Spine1", f"{p}Spine2"],
            "neck": [f"{p}Neck"], "head": f"{p}Head", "side": side,
            "extras": [(f"{p}HeadTop_End", f"{p}Head")]}


def unreal(version=5):
    def side(s):
        s = s.lower()
        fingers = {}
        for f in ("thumb", "index", "middle", "ring", "pinky"):
            chain = [f"{f}_{k:02d}_{s}" for k in (1, 2, 3)]
            if version == 5 and f != "thumb":
                chain.insert(0, f"{f}_metacarpal_{s}")
            fingers[f] = chain
        return {
            "clavicle": f"clavicle_{s}", "upper_arm": [f"upperarm_{s}"], "forearm": [f"lowerarm_{s}"],
            "hand": f"hand_{s}", "fingers": fingers, "leg": [f"thigh_{s}", f"calf_{s}", f"foot_{s}", f"ball_{s}"],
        }

    extras = [("ik_foot_root", "root"), ("ik_foot_l", "ik_foot_root"), ("ik_foot_r", "ik_foot_root"),
              ("ik_hand_root", "root"), ("ik_hand_gun", "ik_hand_root"), ("ik_hand_l", "ik_hand_gun"),
              ("ik_hand_r", "ik_hand_gun")]
    for s in "lr":
        extras += [(f"upperarm_twist_01_{s}", f"upperarm_{s}"), (f"lowerarm_twist_01_{s}", f"lowerarm_{s}"),
                   (f"thigh_twist_01_{s}", f"thigh_{s}"), (f"calf_twist_01_{s}", f"calf_{s}")]
        if version == 5:
            extras += [(f"upperarm_twist_02_{s}", f"upperarm_{s}"), (f"lowerarm_twist_02_{s}", f"lowerarm_{s}")]
    n_spine = 5 if version == 5 else 3
    return {"top": ["root"], "root": "pelvis", "spine": [f"spine_{i:02d}" for i in range(1, n_spine + 1)],
            "neck": ["neck_01", "neck_02"] if version == 5 else ["neck_01"], "head": "head",
            "side": side, "extras": extras}


def cmu():
    """The CMU skeleton as the cgspeed BVH conversion names it."""
    def side(s):
        n = "Left" if s == "L" else "Right"
        return {
            "clavicle": f"{n}Shoulder", "upper_arm": [f"{n}Arm"], "forearm": [f"{n}ForeArm"], "hand": f"{n}Hand",
            "fingers": {"index": [f"{n}FingerBase", f"{n}HandIndex1"], "thumb": [f"{s}Thumb"]},
            "leg": [f"{s}HipJoint", f"{n}UpLeg", f"{n}Leg", f"{n}Foot", f"{n}ToeBase"],
        }

    return {"top": [], "root": "Hips", "spine": ["LowerBack", "Spine", "Spine1"], "neck": ["Neck", "Neck1"],
            "head": "Head", "side": side, "extras": []}


def perception_neuron():
    def side(s):
        n = "Left" if s == "L" else "Right"
        fingers = {"thumb": [f"{n}HandThumb{k}" for k in (1, 2, 3)]}
        for f in ("Index", "Middle", "Ring", "Pinky"):
            fingers[f.lower()] = [f"{n}InHand{f}"] + [f"{n}Hand{f}{k}" for k in (1, 2, 3)]
        return {"clavicle": f"{n}Shoulder", "upper_arm": [f"{n}Arm"], "forearm": [f"{n}ForeArm"],
                "hand": f"{n}Hand", "fingers": fingers, "leg": [f"{n}UpLeg", f"{n}Leg", f"{n}Foot"]}

    return {"top": ["reference"], "root": "Hips", "spine": ["Spine", "Spine1", "Spine2", "Spine3"],
            "neck": ["Neck"], "head": "Head", "side": side, "extras": []}


SPECS = {
    "mixamo": mixamo,
    "unreal_ue4": lambda: unreal(4),
    "unreal_ue5": lambda: unreal(5),
    "cmu_bvh": cmu,
    "perception_neuron": perception_neuron,
}

# Arms below horizontal in each tool's usual rest pose (degrees).
USUAL_ARM_ANGLE = {"mixamo": 0.0, "unreal_ue4": 45.0, "unreal_ue5": 40.0, "cmu_bvh": 0.0, "perception_neuron": 0.0}


# -- layout ---------------------------------------------------------------------------------


def _lerp(a, b, t):
    return tuple(x + (y - x) * t for x, y in zip(a, b))


def _chain(names, parent, start, end):
    out, head = [], start
    for k, name in enumerate(names, start=1):
        tail = _lerp(start, end, k / len(names))
        out.append((name, parent, head, tail))
        parent, head = name, tail
    return out


def bone_table(spec, arm_angle_deg=0.0):
    """[(name, parent, head, tail)] of a spec on a 1.75 m body, arms `arm_angle_deg` below horizontal."""
    bones, parent = [], None
    for k, name in enumerate(spec["top"]):
        bones.append((name, parent, (0.0, 0.0, 0.0), (0.0, 0.1 * (k + 1), 0.0)))
        parent = name
    bones.append((spec["root"], parent, (0.0, 0.0, 0.95), (0.0, 0.0, 1.05)))
    bones += _chain(spec["spine"], spec["root"], (0.0, 0.0, 1.05), (0.0, 0.0, 1.43))
    bones += _chain(spec["neck"], spec["spine"][-1], (0.0, 0.0, 1.43), (0.0, -0.01, 1.54))
    bones.append((spec["head"], spec["neck"][-1], (0.0, -0.01, 1.54), (0.0, -0.01, 1.75)))
    a = math.radians(arm_angle_deg)
    for s in "LR":
        x = 1.0 if s == "L" else -1.0
        side = spec["side"](s)
        shoulder = (x * 0.17, 0.0, 1.42)
        direction = (x * math.cos(a), 0.0, -math.sin(a))
        along = lambda point, length: tuple(p + length * d for p, d in zip(point, direction))  # noqa: E731
        elbow, wrist = along(shoulder, 0.28), along(shoulder, 0.54)
        knuckles = along(shoulder, 0.62)
        bones.append((side["clavicle"], spec["spine"][-1], (x * 0.02, -0.02, 1.40), shoulder))
        bones += _chain(side["upper_arm"], side["clavicle"], shoulder, elbow)
        bones += _chain(side["forearm"], side["upper_arm"][-1], elbow, wrist)
        bones.append((side["hand"], side["forearm"][-1], wrist, knuckles))
        for i, (finger, names) in enumerate(side["fingers"].items()):
            offset = (0.0, -0.03 + 0.015 * i, 0.0)
            start = tuple(k + o for k, o in zip(knuckles, offset))
            bones += _chain(names, side["hand"], start, along(start, 0.025 * len(names)))
        leg_points = [(x * 0.02, 0.0, 0.95), (x * 0.09, 0.0, 0.95), (x * 0.09, 0.0, 0.52),
                      (x * 0.09, -0.01, 0.09), (x * 0.09, -0.12, 0.02), (x * 0.09, -0.19, 0.02)]
        points = leg_points[len(leg_points) - len(side["leg"]) - 1:]
        parent = spec["root"]
        for name, head, tail in zip(side["leg"], points, points[1:]):
            bones.append((name, parent, head, tail))
            parent = name
    tails = {b[0]: b[3] for b in bones}
    for name, parent in spec["extras"]:
        head = tails[parent]
        bones.append((name, parent, head, (head[0], head[1] + 0.05, head[2])))
        tails[name] = bones[-1][3]
    return bones


def names_and_parents(spec):
    table = bone_table(spec)
    return [b[0] for b in table], {b[0]: b[1] for b in table}


# -- a CMU-style BVH file (the cgspeed conversion's hierarchy, Y up, inches) ---------------


def cmu_bvh_text(frames=4):
    """A small BVH with the CMU joint names and hierarchy, T-pose offsets, a few frames."""
    def side(s):
        n, x = ("Left", 1.0) if s == "L" else ("Right", -1.0)
        return [
            (f"{s}HipJoint", "Hips", (0.0, 0.0, 0.0)),
            (f"{n}UpLeg", f"{s}HipJoint", (x * 1.36, -1.79, 0.84)),
            (f"{n}Leg", f"{n}UpLeg", (x * 2.45, -6.73, 0.0)),
            (f"{n}Foot", f"{n}Leg", (x * 2.56, -7.04, 0.0)),
            (f"{n}ToeBase", f"{n}Foot", (x * 0.16, -0.43, 2.32)),
            (f"{n}Shoulder", "Spine1", (0.0, 0.0, 0.0)),
            (f"{n}Arm", f"{n}Shoulder", (x * 3.36, 1.20, -0.31)),
            (f"{n}ForeArm", f"{n}Arm", (x * 4.98, 0.0, 0.0)),
            (f"{n}Hand", f"{n}ForeArm", (x * 3.48, 0.0, 0.0)),
            (f"{n}FingerBase", f"{n}Hand", (0.0, 0.0, 0.0)),
            (f"{n}HandIndex1", f"{n}FingerBase", (x * 0.71, 0.0, 0.0)),
            (f"{s}Thumb", f"{n}Hand", (0.0, 0.0, 0.0)),
        ]

    joints = [("Hips", None, (0.0, 0.0, 0.0)), ("LowerBack", "Hips", (0.0, 0.0, 0.0)),
              ("Spine", "LowerBack", (0.03, 2.04, -0.19)), ("Spine1", "Spine", (0.06, 2.05, -0.04)),
              ("Neck", "Spine1", (0.0, 0.0, 0.0)), ("Neck1", "Neck", (-0.05, 1.75, 0.17)),
              ("Head", "Neck1", (0.10, 1.76, -0.12))] + side("L") + side("R")
    children, offsets = {}, {}
    for name, parent, offset in joints:
        children.setdefault(parent, []).append(name)
        offsets[name] = offset
    lines, n_channels = ["HIERARCHY"], [0]

    def emit(name, depth):
        pad = "\t" * depth
        root = depth == 0
        lines.append(f"{pad}{'ROOT' if root else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}\tOFFSET " + " ".join(f"{c:.6f}" for c in offsets[name]))
        if root:
            lines.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation")
            n_channels[0] += 6
        else:
            lines.append(f"{pad}\tCHANNELS 3 Zrotation Yrotation Xrotation")
            n_channels[0] += 3
        for child in children.get(name, []):
            emit(child, depth + 1)
        if name not in children:
            lines.extend([f"{pad}\tEnd Site", pad + "\t{", f"{pad}\t\tOFFSET 0.000000 0.500000 0.000000", pad + "\t}"])
        lines.append(pad + "}")

    emit("Hips", 0)
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.008333"]
    for f in range(frames):
        values = [0.0] * n_channels[0]
        values[1] = 17.0  # the hips' height, inches
        values[3] = 2.0 * f  # a small turn so the frames differ
        lines.append(" ".join(f"{v:.4f}" for v in values))
    return "\n".join(lines) + "\n"
