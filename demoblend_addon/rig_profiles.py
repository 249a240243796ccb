"""Rig profiles: which bones of the common humanoid namings play DemoBlend's roles (DESIGN.md §4).

Pure Python, no bpy: profiles are data (role -> bone-name templates), `detect()` picks the
profile that explains a list of bone names best and returns the bone map, and
`classify_rest_pose()` tells a T-pose from an A-pose from rest positions. `bone_map.py`
stores the result on the armature. The role vocabulary (`ROLES`, `SIDES`, `FINGERS`, ...)
is the solver's `solver/body.py`, imported as ``..solver.body`` (so, outside Blender, import
this module as the extension lays it out: `tests/support/extension_layout.py`).

Matching rules, shared by every profile:

- a namespace (everything up to the last ``:``, as FBX imports keep it: ``mixamorig:``,
  ``mixamorig1:``, ``Character1:``) is ignored, and so is letter case;
- a template may list alternatives (``"spine.006|spine.005"``); the first present wins;
- ``spine`` is an ordered chain. With the hierarchy (`parents`), the chain is every bone
  between the root and the neck bone, so a rig with one spine bone more than its naming
  usually has still maps completely; without it, the chain is the templates found, in order;
- split bones (Rigify's ``DEF-upper_arm.L`` + ``DEF-upper_arm.L.001`` twist segment, a
  second neck bone such as UE5's ``neck_02``, CMU's ``Neck1``): the role names the first
  bone; the bones between it and the next role's bone in the hierarchy are its
  `segments` (see `role_segments`), which a mapping may share the role's rotation with.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Optional, Sequence

# The role vocabulary (sides, fingers, roles) is the solver's, defined once.
from ..solver.body import (  # noqa: F401  (ROLES, BODY_ROLES, FINGER_ROLES: read as rig_profiles.X)
    ARM_ROLES, BODY_ROLES, CHAIN_ROLES, FINGER_ROLES, FINGERS, LEG_CHAIN, LEG_ROLES, PHALANGES, ROLES, SIDES,
)

# Profile name used when no known naming matches: every role is assigned by hand.
CUSTOM = "custom"
# Fewer roles than this found by the best profile means "not this naming at all".
MIN_ROLES = 4

# Rest-pose kinds (also the identifiers of the Blender enum in bone_map.py).
T_POSE, A_POSE, OTHER_POSE, UNKNOWN_POSE = "T_POSE", "A_POSE", "OTHER", "UNKNOWN"
# Arm angle below the horizontal, degrees: up to T_POSE_MAX is a T-pose, up to A_POSE_MAX
# an A-pose (game mannequins sit around 30-50°, Rigify's metarig at 28°), beyond it arms
# hang (or point up): neither.
T_POSE_MAX_DEG = 20.0
A_POSE_MAX_DEG = 70.0

# Consecutive roles: the bones between the first's bone and the second's are segments of
# the first (twist bones, a second neck bone). `NEXT_ROLE` is read by `role_skeleton`.
NEXT_ROLE = _NEXT_ROLE = {"neck": "head"}
for _side in SIDES:
    _NEXT_ROLE.update({
        f"clavicle.{_side}": f"upper_arm.{_side}",
        f"upper_arm.{_side}": f"forearm.{_side}",
        f"forearm.{_side}": f"hand.{_side}",
        f"thigh.{_side}": f"shin.{_side}",
        f"shin.{_side}": f"foot.{_side}",
    })


@dataclass(frozen=True)
class Profile:
    """One naming convention: role -> name templates, plus marker names that play no role.

    Templates are expanded per side: ``{s}`` -> ``L``/``R``, ``{side}`` -> ``Left``/``Right``.
    `markers` are names typical of the naming (legs, twist bones, metacarpals): they tell
    close namings apart (Mixamo from Perception Neuron, UE4 from UE5).
    """

    name: str
    label: str
    roles: Mapping[str, tuple]  # role -> tuple of templates ("a|b" = alternatives); "spine" -> chain
    markers: tuple = ()
    prefix: str = ""  # regex of an optional prefix (after the namespace) ignored before matching
    note: str = ""  # what a user or the live mapping should know about this kind of rig


@dataclass(frozen=True)
class Detection:
    """The result of `detect`: the profile, the bone map and what is missing.

    `bone_map` maps each found role to its bone name, ``"spine"`` to a list (root first);
    `score` is the fraction of all roles found (1.0 = complete).
    """

    profile: str
    bone_map: dict
    missing_roles: tuple
    score: float
    segments: dict = field(default_factory=dict)

    @property
    def label(self):
        return profile_label(self.profile)

    @property
    def missing_body_roles(self):
        return tuple(r for r in self.missing_roles if r in BODY_ROLES)

    @property
    def note(self):
        profile = PROFILES.get(self.profile)
        return profile.note if profile else ""


@dataclass(frozen=True)
class RestPose:
    """How the arms stand in the rest pose: `kind` and the mean angle below horizontal (degrees)."""

    kind: str
    arm_angle_deg: float


# -- the profiles ---------------------------------------------------------------------------


def _sided(template, side):
    return template.format(s=side, side="Left" if side == "L" else "Right")


def _make(name, label, *, root, spine, neck, head, clavicle, upper_arm, forearm, hand, finger,
          legs=(), markers=(), centre_markers=(), prefix="", note=""):
    """Expand per-side templates into a Profile. `finger(finger, k)` gives a template or None;
    `legs`: the (thigh, shin, foot) templates (the legs are optional roles)."""
    roles = {"root": (root,), "spine": tuple(spine), "neck": (neck,), "head": (head,)}
    expanded_markers = list(centre_markers)
    for side in SIDES:
        for role, template in zip(ARM_ROLES, (clavicle, upper_arm, forearm, hand)):
            roles[f"{role}.{side}"] = (_sided(template, side),)
        for role, template in zip(LEG_CHAIN, legs):
            roles[f"{role}.{side}"] = (_sided(template, side),)
        for f in FINGERS:
            for k in PHALANGES:
                template = finger(f, k)
                if template is not None:
                    roles[f"{f}_{k:02d}.{side}"] = (_sided(template, side),)
        expanded_markers += [_sided(m, side) for m in markers]
    return Profile(name, label, roles, tuple(expanded_markers), prefix, note)


def _rigify(name, label, prefix, note, extra_markers):
    p = prefix
    return _make(
        name, label,
        root=f"{p}spine",
        spine=[f"{p}spine.001", f"{p}spine.002", f"{p}spine.003"],
        neck=f"{p}spine.004",
        # The human metarig's head is spine.006 (spine.005 is the upper neck); shorter
        # spines put the head one bone lower.
        head=f"{p}spine.006|{p}spine.005",
        clavicle=f"{p}shoulder.{{s}}",
        upper_arm=f"{p}upper_arm.{{s}}",
        forearm=f"{p}forearm.{{s}}",
        hand=f"{p}hand.{{s}}",
        finger=lambda f, k: f"{p}thumb.{k:02d}.{{s}}" if f == "thumb" else f"{p}f_{f}.{k:02d}.{{s}}",
        legs=(f"{p}thigh.{{s}}", f"{p}shin.{{s}}", f"{p}foot.{{s}}"),
        markers=[f"{p}palm.0{i}.{{s}}" for i in (1, 2, 3, 4)]
        + [f"{p}thigh.{{s}}", f"{p}shin.{{s}}", f"{p}foot.{{s}}", f"{p}toe.{{s}}", f"{p}pelvis.{{s}}",
           f"{p}breast.{{s}}"] + list(extra_markers),
        centre_markers=[f"{p}spine.005"],
        note=note,
    )


def _unreal(name, label, n_spine, extra_centre, extra_markers):
    return _make(
        name, label,
        root="pelvis",
        spine=[f"spine_{i:02d}" for i in range(1, n_spine + 1)],
        neck="neck_01",
        head="head",
        clavicle="clavicle_{s}",
        upper_arm="upperarm_{s}",
        forearm="lowerarm_{s}",
        hand="hand_{s}",
        finger=lambda f, k: f"{f}_{k:02d}_{{s}}",
        legs=("thigh_{s}", "calf_{s}", "foot_{s}"),
        markers=["thigh_{s}", "calf_{s}", "foot_{s}", "ball_{s}", "upperarm_twist_01_{s}",
                 "lowerarm_twist_01_{s}", "thigh_twist_01_{s}", "calf_twist_01_{s}"] + list(extra_markers),
        centre_markers=["root", "ik_hand_root", "ik_foot_root"] + list(extra_centre),
        note="The mannequin's 'root' bone sits on the ground; the 'pelvis' plays the root role.",
    )


def _biped(name, label, spine, finger, markers, centre_markers, prefix="", note=""):
    """The Left/Right CamelCase family (Mixamo, CMU BVH, Perception Neuron)."""
    return _make(
        name, label,
        root="Hips", spine=spine, neck="Neck", head="Head",
        clavicle="{side}Shoulder", upper_arm="{side}Arm", forearm="{side}ForeArm", hand="{side}Hand",
        finger=finger, legs=("{side}UpLeg", "{side}Leg", "{side}Foot"),
        markers=["{side}UpLeg", "{side}Leg", "{side}Foot"] + list(markers),
        centre_markers=centre_markers, prefix=prefix, note=note,
    )


def _camel_finger(f, k):
    return f"{{side}}Hand{f.capitalize()}{k}"


def _cmu_finger(f, k):
    # The CMU skeleton has one finger segment and a thumb: LeftHandIndex1 and LThumb.
    if k != 1:
        return None
    return {"thumb": "{s}Thumb", "index": "{side}HandIndex1"}.get(f)


_PROFILE_LIST = [
    _make(
        "sample", "DemoBlend Sample Humanoid",
        root="hips", spine=["spine_01", "spine_02", "spine_03"], neck="neck", head="head",
        clavicle="clavicle.{s}", upper_arm="upper_arm.{s}", forearm="forearm.{s}", hand="hand.{s}",
        finger=lambda f, k: f"{f}_{k:02d}.{{s}}",
        legs=("thigh.{s}", "shin.{s}", "foot.{s}"),
        markers=["thigh.{s}", "shin.{s}", "foot.{s}", "toe.{s}"],
    ),
    _rigify("rigify_metarig", "Rigify Metarig", "", "", ()),
    _rigify(
        "rigify_deform", "Rigify Generated Rig (DEF- bones)", "DEF-",
        "The DEF- bones follow the rig's controls through constraints: drive them with "
        "those constraints muted, or pose the controls. Twist segments (.001) are segments "
        "of their role.",
        ["DEF-upper_arm.{s}.001", "DEF-forearm.{s}.001", "DEF-thigh.{s}.001", "DEF-shin.{s}.001"],
    ),
    _rigify(
        "rigify_org", "Rigify Generated Rig (ORG- bones)", "ORG-",
        "The ORG- bones keep the metarig's rest pose and follow the FK/IK controls through "
        "constraints; the DEF- map is the one that deforms.",
        ["ORG-heel.02.{s}"],
    ),
    _biped(
        "mixamo", "Mixamo",
        spine=["Spine", "Spine1", "Spine2"], finger=_camel_finger,
        markers=["{side}ToeBase", "{side}Toe_End"] + [f"{{side}}Hand{f.capitalize()}4" for f in FINGERS],
        centre_markers=["HeadTop_End"],
        # Exporters that cannot keep the ':' write mixamorig_Hips or mixamorigHips.
        prefix=r"mixamorig\d*_?",
    ),
    _unreal("unreal_ue4", "Unreal Mannequin (UE4)", 3, (), ()),
    _unreal(
        "unreal_ue5", "Unreal Mannequin (UE5)", 5, ("neck_02",),
        [f"{f}_metacarpal_{{s}}" for f in FINGERS[1:]] + ["upperarm_twist_02_{s}", "lowerarm_twist_02_{s}"],
    ),
    _biped(
        "cmu_bvh", "CMU Motion Capture (BVH)",
        spine=["LowerBack", "Spine", "Spine1"], finger=_cmu_finger,
        markers=["{s}HipJoint", "{side}FingerBase", "{side}ToeBase"], centre_markers=["Neck1"],
        note="CMU skeletons have one finger segment and a thumb: the other finger roles stay empty.",
    ),
    _biped(
        "perception_neuron", "Perception Neuron (BVH)",
        spine=["Spine", "Spine1", "Spine2", "Spine3"], finger=_camel_finger,
        markers=[f"{{side}}InHand{f.capitalize()}" for f in FINGERS[1:]], centre_markers=["reference", "Neck1"],
    ),
]

# Profile name -> Profile, in the order ties are broken (the more common naming first).
PROFILES = {p.name: p for p in _PROFILE_LIST}


def profile_label(name):
    """The user-facing label of a profile name ('custom' and unknown names included)."""
    if name in PROFILES:
        return PROFILES[name].label
    return "Custom (assigned by hand)" if name == CUSTOM else name


# -- detection ------------------------------------------------------------------------------


def _key(name, prefix_re):
    key = name.rsplit(":", 1)[-1]
    if prefix_re is not None:
        key = prefix_re.sub("", key, count=1)
    return key.lower()


def _index(bone_names, prefix):
    """Normalised name -> bone name (the first bone wins when two normalise alike)."""
    prefix_re = re.compile(f"^(?:{prefix})", re.IGNORECASE) if prefix else None
    index = {}
    for name in bone_names:
        index.setdefault(_key(name, prefix_re), name)
    return index


def _find(index, template):
    for alternative in template.split("|"):
        bone = index.get(alternative.lower())
        if bone is not None:
            return bone
    return None


def _hierarchy_chain(parents, top, bottom, limit):
    """Bones strictly between `top` and `bottom` (top first), or None if `top` is no ancestor."""
    chain = []
    bone = parents.get(bottom)
    while bone is not None and len(chain) <= limit:
        if bone == top:
            return list(reversed(chain))
        chain.append(bone)
        bone = parents.get(bone)
    return None


@dataclass
class _Match:
    profile: Profile
    bone_map: dict
    explained: int  # how many of the rig's bones this naming accounts for


def _match(profile, bone_names, parents):
    index = _index(bone_names, profile.prefix)
    bone_map, explained = {}, set()
    for role, templates in profile.roles.items():
        if role in CHAIN_ROLES:
            chain = [b for b in (_find(index, t) for t in templates) if b is not None]
            explained.update(chain)
            if chain:
                bone_map[role] = chain
        else:
            bone = _find(index, templates[0])
            if bone is not None:
                bone_map[role] = bone
                explained.add(bone)
    explained.update(b for b in (_find(index, m) for m in profile.markers) if b is not None)
    if parents and "root" in bone_map and "neck" in bone_map:
        chain = _hierarchy_chain(parents, bone_map["root"], bone_map["neck"], len(bone_names))
        # The hierarchy wins when it holds every spine bone the names found (it may hold
        # more: a spine_04 the naming did not expect).
        if chain and set(bone_map.get("spine", ())) <= set(chain):
            bone_map["spine"] = chain
    return _Match(profile, bone_map, len(explained))


def role_segments(bone_map, parents):
    """Role -> bones between its bone and the next role's bone (twist segments, upper neck).

    ``{"upper_arm.L": ("DEF-upper_arm.L.001",), "neck": ("neck_02",)}``; roles without
    segments are left out. Needs the hierarchy (bone -> parent name or None).
    """
    if not parents:
        return {}
    segments = {}
    for role, next_role in _NEXT_ROLE.items():
        bone, next_bone = bone_map.get(role), bone_map.get(next_role)
        if not bone or not next_bone:
            continue
        chain = _hierarchy_chain(parents, bone, next_bone, len(parents))
        if chain:
            segments[role] = tuple(chain)
    return segments


def missing_roles(bone_map):
    """Roles of `ROLES` that `bone_map` does not assign, in role order."""
    return tuple(r for r in ROLES if not bone_map.get(r))


def detect(bone_names: Iterable[str], parents: Optional[Mapping[str, Optional[str]]] = None,
           profile: Optional[str] = None) -> Detection:
    """The bone map of an armature from its bone names (and hierarchy, when given).

    `parents` maps bone name -> parent name (None for a root); it makes spine chains and
    segments follow the real hierarchy. `profile` forces one profile instead of the best.
    The best profile finds the most roles, then explains the most bones (markers
    included), then comes first in `PROFILES`. Fewer than MIN_ROLES found: `CUSTOM`, empty.
    """
    names = list(bone_names)
    parents = dict(parents) if parents else None
    if profile is not None:
        if profile not in PROFILES:
            raise KeyError(f"unknown rig profile '{profile}' (known: {', '.join(PROFILES)})")
        candidates = [PROFILES[profile]]
    else:
        candidates = list(PROFILES.values())
    matches = [_match(p, names, parents) for p in candidates]
    order = {name: i for i, name in enumerate(PROFILES)}
    best = max(matches, key=lambda m: (len(m.bone_map), m.explained, -order[m.profile.name]))
    if profile is None and len(best.bone_map) < MIN_ROLES:
        return Detection(CUSTOM, {}, ROLES, 0.0, {})
    bone_map = {r: best.bone_map[r] for r in ROLES if r in best.bone_map}
    return Detection(
        profile=best.profile.name,
        bone_map=bone_map,
        missing_roles=missing_roles(bone_map),
        score=len(bone_map) / len(ROLES),
        segments=role_segments(bone_map, parents),
    )


def describe_missing(roles: Sequence[str], limit: int = 12) -> str:
    """A short human list of missing roles: fingers grouped ("middle_01-03.L/R")."""
    plain, fingers = [], {}
    for role in roles:
        base, _, side = role.partition(".")
        finger, _, k = base.rpartition("_")
        if finger in FINGERS and k.isdigit():
            fingers.setdefault((finger, side), []).append(int(k))
        else:
            plain.append(role)
    grouped = {}
    for (finger, side), ks in fingers.items():
        ks = sorted(ks)
        if ks == list(range(ks[0], ks[-1] + 1)) and len(ks) > 1:
            span = f"{ks[0]:02d}-{ks[-1]:02d}"
        else:
            span = ",".join(f"{k:02d}" for k in ks)
        grouped.setdefault((finger, span), []).append(side)
    words = plain + [f"{finger}_{span}.{'/'.join(sides)}" for (finger, span), sides in grouped.items()]
    if len(words) > limit:
        words = words[:limit] + [f"and {len(words) - limit} more"]
    return ", ".join(words)


# -- rest pose ------------------------------------------------------------------------------


def arm_angle_deg(shoulder, elbow, up=(0.0, 0.0, 1.0)):
    """Angle of the upper arm (shoulder -> elbow) below the horizontal plane, in degrees.

    0 is horizontal (a T-pose), positive is lowered, negative raised.
    """
    d = [e - s for s, e in zip(shoulder, elbow)]
    length = math.sqrt(sum(c * c for c in d))
    up_length = math.sqrt(sum(c * c for c in up))
    if length == 0.0 or up_length == 0.0:
        raise ValueError("the upper arm has no length, or 'up' is zero")
    along_up = sum(c * u for c, u in zip(d, up)) / (length * up_length)
    return -math.degrees(math.asin(max(-1.0, min(1.0, along_up))))


def classify_rest_pose(arms: Iterable[tuple], up=(0.0, 0.0, 1.0),
                       t_pose_max_deg=T_POSE_MAX_DEG, a_pose_max_deg=A_POSE_MAX_DEG) -> RestPose:
    """T-pose, A-pose, other or unknown from (shoulder, elbow) rest positions of the arms.

    Positions must be in one frame where `up` is up (world space for an armature object).
    The mean angle of the arms given decides; no arms gives UNKNOWN.
    """
    angles = [arm_angle_deg(shoulder, elbow, up) for shoulder, elbow in arms]
    if not angles:
        return RestPose(UNKNOWN_POSE, float("nan"))
    angle = sum(angles) / len(angles)
    if abs(angle) <= t_pose_max_deg:
        kind = T_POSE
    elif t_pose_max_deg < angle <= a_pose_max_deg:
        kind = A_POSE
    else:
        kind = OTHER_POSE
    return RestPose(kind, angle)
