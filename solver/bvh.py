"""A small BVH reader: motion-capture files as solver Skeletons and MotionClips.

Enough of the format for mocap exports (CMU, Perception Neuron, SmartBody conversions):
ROOT / JOINT / End Site hierarchy, OFFSET, CHANNELS with any rotation order, MOTION with
Frames and Frame Time. The result is in Blender's frame: metres (times `scale`), Z up.
BVH files are Y up; the up-axis conversion sits in the root's rest rotation (+90 degrees
about X, as Blender's BVH importer does), so the joints' own rotations are the file's.

Rotations: a joint's local rotation is the product of its rotation channels in the order
listed (`Zrotation Xrotation Yrotation` -> Rz Rx Ry). Rest rotations are identity (BVH
rest frames are parallel to the root's). Translations: the root's position channels
become the clip's root translation (relative to its OFFSET); per-joint position channels
of other joints (some exporters write them, nearly constant) are dropped -- the rig keeps
its OFFSETs. A root that never moves and has one child (a "reference" node) is dropped and
its child becomes the root, so the root translation is the body's.

End Sites become the skeleton's `tips` (where a leaf bone ends, for pointing axes). Frames:
the file's first frame is Blender frame 1 (as the BVH importer places it, and as BVH tools
count), so `BvhMotion.clip(param_frame)` takes the frame numbers an annotation gives.
"""

import math
from dataclasses import dataclass

import numpy as np

from . import quat
from .clip import MotionClip
from .errors import SolverError
from .skeleton import Skeleton

def _is_float(token):
    try:
        float(token)
    except ValueError:
        return False
    return True


_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True, eq=False)
class BvhMotion:
    """A parsed BVH take: skeleton, local rotations (F, J, 4), root translation (F, 3), fps."""

    skeleton: Skeleton
    rotations: np.ndarray
    root_translation: np.ndarray
    fps: float
    end_sites: dict  # joint name -> End Site offset (metres), the tip of a leaf bone
    name: str = ""

    @property
    def n_frames(self):
        return self.rotations.shape[0]

    def clip(self, param_frame, trim=None, frame_start=1):
        """A MotionClip of this take; param_frame and trim are Blender frame numbers.

        frame_start: the frame number of the file's first frame -- 1, as Blender's BVH
        importer places it by default (its "Start Frame"), and as BVH tools count frames.
        """
        return MotionClip(self.skeleton, self.rotations, self.root_translation, self.fps,
                          param_frame, trim, self.name, frame_start=frame_start)


def read_bvh(path, scale=0.01, z_up=True):
    """Parse a BVH file. scale: file units to metres (0.01 for centimetres)."""
    path = str(path)
    try:
        with open(path, encoding="utf-8", errors="replace") as handle:
            text = handle.read()
    except OSError as exc:
        raise SolverError(f"cannot read BVH file '{path}': {exc.strerror}") from None
    name = path.replace("\\", "/").rsplit("/", 1)[-1].rsplit(".", 1)[0]
    return parse_bvh(text, scale, z_up, name=name, source=path)


def parse_bvh(text, scale=0.01, z_up=True, name="", source="<bvh>"):
    """Parse BVH text; `source` names the file in error messages (SolverError)."""
    tokens = text.split()
    pos = 0

    def fail(message):
        raise SolverError(f"BVH '{source}': {message} (near token {pos})")

    def take():
        nonlocal pos
        if pos >= len(tokens):
            fail("unexpected end of file")
        pos += 1
        return tokens[pos - 1]

    def expect(word):
        got = take()
        if got.upper() != word.upper():
            fail(f"expected '{word}', found '{got}'")

    def number(what, integer=False, minimum=None):
        """The next token as a finite number (an int with `integer`), else fail naming `what`."""
        token = take()
        try:
            value = int(token) if integer else float(token)
        except ValueError:
            fail(f"{what} must be {'an integer' if integer else 'a number'}, found '{token}'")
        if not integer and not math.isfinite(value):
            fail(f"{what} must be finite, found '{token}'")
        if minimum is not None and value < minimum:
            fail(f"{what} must be at least {minimum}, found '{token}'")
        return value

    if not tokens or take().upper() != "HIERARCHY":
        fail("not a BVH file (no HIERARCHY)")
    names, parents, offsets, channels, end_sites = [], [], [], [], {}

    def joint(parent):
        joint_name = take()
        index = len(names)
        names.append(joint_name)
        parents.append(parent)
        expect("{")
        expect("OFFSET")
        offsets.append([number(f"OFFSET of joint '{joint_name}'") for _ in range(3)])
        channels.append([])
        while True:
            word = take()
            upper = word.upper()
            if upper == "CHANNELS":
                count = number(f"CHANNELS count of joint '{joint_name}'", integer=True, minimum=0)
                if count > 6:
                    fail(f"CHANNELS count of joint '{joint_name}' is {count}; a joint has at most 6")
                channels[index] = [take() for _ in range(count)]
            elif upper == "JOINT":
                joint(index)
            elif upper == "END":
                expect("Site")
                expect("{")
                expect("OFFSET")
                end_sites[joint_name] = [number(f"End Site OFFSET of joint '{joint_name}'") for _ in range(3)]
                expect("}")
            elif word == "}":
                return
            else:
                fail(f"unexpected '{word}' in joint '{joint_name}'")

    expect("ROOT")
    joint(-1)
    if pos < len(tokens) and tokens[pos].upper() == "ROOT":
        fail("several ROOT hierarchies are not supported")
    expect("MOTION")
    expect("Frames:")
    n_frames = number("Frames", integer=True, minimum=1)
    expect("Frame")
    expect("Time:")
    frame_time = number("Frame Time")
    if frame_time <= 0.0:
        fail("Frame Time must be positive")
    n_channels = sum(len(c) for c in channels)
    values = tokens[pos:pos + n_frames * n_channels]
    if len(values) < n_frames * n_channels:
        fail(f"MOTION has {len(values)} numbers, {n_frames} frames x {n_channels} channels expected")
    try:
        data = np.array(values, dtype=float).reshape(n_frames, n_channels)
    except ValueError:
        bad = next(i for i, v in enumerate(values) if not _is_float(v))
        pos += bad
        fail(f"MOTION value '{values[bad]}' (frame {bad // max(n_channels, 1) + 1}, "
             f"channel {bad % max(n_channels, 1) + 1}) is not a number")
    finite = np.isfinite(data)
    if not finite.all():
        bad = int(np.flatnonzero(~finite.ravel())[0])
        pos += bad
        fail(f"MOTION value '{values[bad]}' (frame {bad // n_channels + 1}, channel {bad % n_channels + 1}) "
             "is not finite")
    pos += len(values)

    n_joints = len(names)
    rotations = np.tile(quat.IDENTITY, (n_frames, n_joints, 1))
    positions = np.zeros((n_frames, n_joints, 3))
    column = 0
    for j, chans in enumerate(channels):
        for ch in chans:
            kind, axis = ch[1:].lower(), ch[0].upper()
            if axis not in _AXES or kind not in ("rotation", "position"):
                fail(f"unknown channel '{ch}' of joint '{names[j]}'")
            values_j = data[:, column]
            if kind == "rotation":
                q = quat.from_axis_angle(np.broadcast_to(_AXES[axis], (n_frames, 3)), np.radians(values_j))
                rotations[:, j] = quat.multiply(rotations[:, j], q)
            else:
                positions[:, j, "XYZ".index(axis)] = values_j
            column += 1
    offsets = np.array(offsets, dtype=float)
    root_translation = (positions[:, 0] - offsets[0]) if any(c[1:].lower() == "position" for c in channels[0]) \
        else np.zeros((n_frames, 3))

    # Drop a static single-child root (a "reference" node): the body's root is its child.
    children = [j for j in range(n_joints) if parents[j] == 0]
    static_root = (np.allclose(root_translation, 0.0) and np.allclose(np.abs(rotations[:, 0, 0]), 1.0)
                   and np.allclose(offsets[0], 0.0) and len(children) == 1)
    if static_root and n_joints > 1:
        child = children[0]
        has_pos = any(c[1:].lower() == "position" for c in channels[child])
        root_translation = positions[:, child] - offsets[child] if has_pos else np.zeros((n_frames, 3))
        keep = list(range(1, n_joints))
        names = [names[j] for j in keep]
        parents = [-1 if parents[j] == 0 else parents[j] - 1 for j in keep]
        offsets = offsets[keep]
        rotations = rotations[:, keep]

    rest_rotations = np.tile(quat.IDENTITY, (len(names), 1))
    if z_up:
        rest_rotations[0] = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), math.pi / 2.0)
        # The root's offset is in the armature frame, which is now Z up.
        offsets = offsets.copy()
        offsets[0] = quat.rotate(rest_rotations[0], offsets[0])
    ends = {k: np.array(v) * scale for k, v in end_sites.items() if k in names}
    # End Sites are the bones' tips: where a leaf bone points (see Skeleton.bone_axis).
    skeleton = Skeleton(tuple(names), np.array(parents), offsets * scale, rest_rotations, ends)
    return BvhMotion(skeleton, quat.make_continuous(rotations, axis=0), root_translation * scale,
                     1.0 / frame_time, ends, name)
