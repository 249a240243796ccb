"""A performer driven by real human motion, and a capture check whose truth is independent of DemoBlend.

Issue 13's measurement harness. The synthetic performer (`sample_rigs/performer.py`) makes
its ground truth with the same calibration, mapping and IK code as the pipeline it tests,
so its errors are circular. Here the truth is ONLY the source skeleton's own forward
kinematics, written below in numpy (BVH parsing included); nothing of `solver/`'s
calibration, mapping or IK is imported.

* `read_bvh` / `SourceMotion`: any BVH (the Perception Neuron gestures in
  ``tests/data/pn-gestures/`` by default; 60 joints with fingers, centimetres, Y up),
  resampled at any time (slerp between frames) and FK'd into Blender's frame (metres, Z up,
  the character facing -Y, as Blender's BVH importer places it).
* `perform`: a take timeline: a held T-pose (the BVH rest pose, turned to the first frame's
  heading), a WiiMote Home press after a second of it, then excerpts of the BVH files, each
  bracketed by A presses with B at its annotated ``emphasis`` frame (``phases.json``).
* `write_take`: trackers strapped onto the SOURCE skeleton (spine belt on the hips, glasses
  on the head, marker clusters on the backs of the hands; each off its joint and at a
  mounting rotation), sampled at 120 Hz with optical noise, single-sample dropouts and
  occlusion bursts, a transport latency with jitter, and a device clock with drift. Glove
  curls come from the source's finger joints (flexion of the three phalanges). Every
  device stream is made by an encoder that is NOT the project's: VMC bundles by
  python-osc (``/VMC/Ext/T`` + ``/VMC/Ext/Tra/Pos``, Unity's frame), MDV1 glove frames by
  PyPI ``cobs`` and ``crc`` (CRC-16/CCITT-FALSE), WiiMote 0x31 reports and the EEPROM
  calibration block by ``struct`` from devices.md. They are decoded by the project's device
  parsers and written with `TakeWriter`, as a live session records them.
* `IndependentTake.truth(t)` and `compare`: where the rig SHOULD be, from the source FK
  alone, scaled by the body ratio the paper's eq. 1 defines (measured here from the two
  skeletons' geometry: the source's FK T-pose, the rig's bones as Blender holds them), and
  the errors: hand position (mm), elbow direction (angle between the source's and the rig's
  upper-arm/forearm plane normals), trunk direction and lean, head orientation (degrees),
  finger curl (0..1 units of a fist).
* `rig_frames` (needs bpy): the poses a recorded Action puts the rig in, read back from
  Blender (``frame_set`` + pose bones), with each frame's time on the take's clock.

Conventions: quaternions (w, x, y, z); times in seconds of the performance; a take's host
clock is ``T0_NS + t * 1e9 + latency``.
"""

from __future__ import annotations

import json
import math
import pathlib
import struct
import sys
from dataclasses import dataclass, field

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import cobs.cobs  # noqa: E402  (independent encoders: test-only requirements, tests/requirements/test-extra.txt)
import crc  # noqa: E402
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder  # noqa: E402
from pythonosc.osc_message_builder import OscMessageBuilder  # noqa: E402

# The device layer is what these streams test: its parsers decode them, its writer stores them.
from demoblend_addon.devices import mdv1, takefile, vmc, wiimote  # noqa: E402
from demoblend_addon.devices.glove import FingerCalibration  # noqa: E402

DATA = ROOT / "tests" / "data" / "pn-gestures"
GENERATOR = "tests.support.independent_performer"
GENERATOR_VERSION = 1

T0_NS = 7_000_000_000_000
CREATED_UTC = "2026-12-17T08:00:00.000000Z"

TRACKER_HZ = 120
GLOVE_HZ = 60
WIIMOTE_HZ = 100

# Realistic tracking: optical noise ~0.5 mm / 0.15 deg per axis, 0.5 % single-sample drops,
# occlusion bursts (hands more often), 3 ms transport latency with a ~0.4 ms jitter tail,
# a device clock 60 ppm fast.
POSITION_NOISE_M = 0.0005
ROTATION_NOISE_RAD = math.radians(0.15)
DROP_PROBABILITY = 0.005
BURSTS_PER_S = {"spine": 0.01, "head": 0.02, "hand.L": 0.08, "hand.R": 0.08}
BURST_S = (0.05, 0.15)
LATENCY_NS = 3_000_000
JITTER_NS = 400_000          # exponential tail, clipped at 4 ms
CLOCK_DRIFT = 60e-6
VMC_DEVICE_T0 = 512.125      # the sender's clock (s) at the start of the take
GLOVE_DEVICE_T0_US = 3_100_000
# An honest set-up sheet (tracker -> wrist) is measured with a ruler: ~1.5 mm per axis.
SETUP_SHEET_ERROR_M = 0.0015

TPOSE_S = 2.0                # held T-pose; Home pressed at HOME_S (the pipeline calibrates on the second before)
HOME_S = 1.6
BLEND_S = 0.8                # from the T-pose, and between excerpts
PRESS_S = 0.1

# Which source joints carry what. PN names (the Perception Neuron hierarchy); any BVH with
# other names passes its own `JointNames`.
@dataclass(frozen=True)
class JointNames:
    hips: str = "Hips"
    neck: str = "Neck"
    head: str = "Head"
    shoulder: dict = field(default_factory=lambda: {"L": "LeftArm", "R": "RightArm"})
    elbow: dict = field(default_factory=lambda: {"L": "LeftForeArm", "R": "RightForeArm"})
    wrist: dict = field(default_factory=lambda: {"L": "LeftHand", "R": "RightHand"})
    # finger -> its three phalanx joints (the third's end site is the tip), {side}: Left/Right
    fingers: dict = field(default_factory=lambda: {
        "thumb": ("{side}HandThumb1", "{side}HandThumb2", "{side}HandThumb3"),
        "index": ("{side}HandIndex1", "{side}HandIndex2", "{side}HandIndex3"),
        "middle": ("{side}HandMiddle1", "{side}HandMiddle2", "{side}HandMiddle3"),
        "ring": ("{side}HandRing1", "{side}HandRing2", "{side}HandRing3"),
        "pinky": ("{side}HandPinky1", "{side}HandPinky2", "{side}HandPinky3"),
    })

    def finger_joints(self, side, finger):
        word = {"L": "Left", "R": "Right"}[side]
        return tuple(n.format(side=word) for n in self.fingers[finger])


PN_NAMES = JointNames()
FINGERS = ("thumb", "index", "middle", "ring", "pinky")
SIDES = ("L", "R")
# A fist, as the glove's calibration defines curl 1: total flexion of the three joints
# (MCP + PIP + DIP; thumb CMC + MCP + IP), degrees.
FIST_FLEXION_DEG = {"thumb": 150.0, "index": 255.0, "middle": 255.0, "ring": 255.0, "pinky": 255.0}

# Trackers on the source: the joint each rides, its offset from the joint (metres, in the
# joint's frame = Blender's axes in the rest pose: X left, -Y forward, Z up) and its mounting
# (tracker rotation = joint rotation * mounting; axis, angle).
TRACKER_JOINT = {"spine": "hips", "head": "head", "hand.L": "wrist.L", "hand.R": "wrist.R"}
TRACKER_OFFSET = {"spine": (0.0, 0.10, 0.06), "head": (0.0, -0.10, 0.11),
                  "hand.L": (0.05, 0.0, 0.035), "hand.R": (-0.05, 0.0, 0.035)}
TRACKER_MOUNTING = {"spine": ((0.2, -1.0, 0.4), 1.7), "head": ((1.0, 0.3, -0.2), -1.1),
                    "hand.L": ((0.1, 1.0, 0.8), 0.9), "hand.R": ((0.9, -0.2, -0.6), 2.3)}
VMC_SERIALS = {"spine": "LHR-DB0001", "head": "LHR-DB0002", "hand.L": "LHR-DB0003", "hand.R": "LHR-DB0004"}
# The glove's 12-bit flex readings of this performer's open hand and fist, per finger.
GLOVE_OPEN_ADC = (610, 655, 590, 630, 700)
GLOVE_FIST_ADC = (2710, 3150, 3240, 3080, 2950)
GLOVE_ADC_NOISE = 4.0
WIIMOTE_ZERO = (512, 515, 508)
WIIMOTE_ONE_G = (618, 621, 613)

# Blender <- BVH (Y up, facing +Z): x, -z, y, as Blender's importer (axis_forward=-Z, axis_up=Y).
_TO_BLENDER = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
# Unity (VMC) <- Blender: VMC is left-handed, Y up, Z forward, X right; Blender = M @ Unity.
_UNITY_TO_BLENDER = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


# ---------------------------------------------------------------------------------------
# Quaternions and rotation matrices (own helpers: nothing of solver.quat)
# ---------------------------------------------------------------------------------------


def q_mul(a, b):
    aw, ax, ay, az = np.moveaxis(np.asarray(a, float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, float), -1, 0)
    return np.stack((aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw), axis=-1)


def q_axis_angle(axis, angle):
    axis = np.asarray(axis, float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, float)[..., None]
    return np.concatenate((np.cos(half), np.sin(half) * axis), axis=-1)


def q_to_matrix(q):
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack((
        np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), axis=-1),
        np.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), axis=-1),
        np.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), axis=-1)), axis=-2)


def matrix_to_q(m):
    """Quaternion of rotation matrices (..., 3, 3), w >= 0 (Shepperd's method)."""
    m = np.asarray(m, float)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    out = np.empty((len(m), 4))
    for i, r in enumerate(m):
        t = np.trace(r)
        if t > 0:
            s = 2.0 * math.sqrt(1.0 + t)
            out[i] = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
        elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
            s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
            out[i] = ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
        elif r[1, 1] > r[2, 2]:
            s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
            out[i] = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
        else:
            s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
            out[i] = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)
    out *= np.where(out[:, :1] < 0, -1.0, 1.0)
    return out.reshape(shape + (4,))


def q_slerp(a, b, u):
    a, b = np.asarray(a, float), np.asarray(b, float)
    u = np.asarray(u, float)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    small = theta < 1e-6
    sin = np.where(small, 1.0, np.sin(theta))
    wa = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / sin)
    wb = np.where(small, u, np.sin(u * theta) / sin)
    out = wa * a + wb * b
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def rotation_angle(m):
    """Angle (rad) of rotation matrices (..., 3, 3)."""
    return np.arccos(np.clip((np.trace(m, axis1=-2, axis2=-1) - 1.0) * 0.5, -1.0, 1.0))


def angle_between(u, v):
    """Angle (rad) between vectors (..., 3), robust near 0 and pi."""
    u, v = np.asarray(u, float), np.asarray(v, float)
    return np.arctan2(np.linalg.norm(np.cross(u, v), axis=-1), np.sum(u * v, axis=-1))


def _yaw_matrix(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def minimum_jerk(s):
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


# ---------------------------------------------------------------------------------------
# BVH: parse, sample, forward kinematics
# ---------------------------------------------------------------------------------------


@dataclass
class Bvh:
    """A parsed BVH file: the hierarchy (parents before children) and its frames."""

    path: pathlib.Path
    names: list
    parents: list
    offsets: np.ndarray          # (J, 3) BVH units
    end_sites: dict              # joint index -> (3,) offset of its End Site
    channels: list               # per joint: channel names in file order
    frames: np.ndarray           # (F, C)
    frame_time: float

    def index(self, name):
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"{self.path.name}: no joint '{name}' (joints: {', '.join(self.names[:8])}, ...)") from None


def read_bvh(path):
    """Parse a BVH file; raises ValueError naming the file and the token on bad input."""
    path = pathlib.Path(path)
    text = path.read_text(encoding="utf-8", errors="strict")
    head, sep, motion = text.partition("MOTION")
    if not sep:
        raise ValueError(f"{path}: no MOTION section")
    tokens = head.split()
    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    stack, k, pending_end = [], 0, False

    def take(n):
        nonlocal k
        out = tokens[k:k + n]
        if len(out) < n:
            raise ValueError(f"{path}: hierarchy ends early at token {k}")
        k += n
        return out

    if take(1)[0] != "HIERARCHY":
        raise ValueError(f"{path}: does not start with HIERARCHY")
    while k < len(tokens):
        word = take(1)[0]
        if word in ("ROOT", "JOINT"):
            names.append(take(1)[0])
            parents.append(stack[-1] if stack else -1)
            channels.append([])
            offsets.append(None)
        elif word == "End":
            take(1)  # "Site"
            pending_end = True
        elif word == "{":
            stack.append(-2 if pending_end else len(names) - 1)
            if pending_end:
                pending_end = False
        elif word == "}":
            stack.pop()
        elif word == "OFFSET":
            value = np.array([float(v) for v in take(3)])
            if stack[-1] == -2:
                end_sites[[s for s in stack if s >= 0][-1]] = value
            else:
                offsets[-1] = value
        elif word == "CHANNELS":
            n = int(take(1)[0])
            channels[-1] = take(n)
        else:
            raise ValueError(f"{path}: unexpected token '{word}' at token {k - 1}")
    # End Site braces pushed -2: parents recorded above never see them (a joint cannot be in an End Site)
    lines = motion.strip().splitlines()
    n_frames = int(lines[0].split(":")[1])
    frame_time = float(lines[1].split(":")[1])
    frames = np.array([[float(v) for v in line.split()] for line in lines[2:2 + n_frames]])
    width = sum(len(c) for c in channels)
    if frames.shape != (n_frames, width):
        raise ValueError(f"{path}: {frames.shape[0]} frames of {frames.shape[1] if frames.ndim == 2 else 0} "
                         f"values, the header says {n_frames} of {width}")
    if not (np.all(np.isfinite(frames)) and frame_time > 0):
        raise ValueError(f"{path}: non-finite motion values or frame time")
    return Bvh(path, names, parents, np.array(offsets, float), end_sites, channels, frames, frame_time)


_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def bvh_local_channels(bvh):
    """Per frame and joint: local rotation quaternions (F, J, 4) and translations (F, J, 3)
    (the position channels where a joint has them, else its offset), BVH axes and units."""
    n = len(bvh.frames)
    rotations = np.tile([1.0, 0.0, 0.0, 0.0], (n, len(bvh.names), 1))
    translations = np.tile(bvh.offsets, (n, 1, 1))
    column = 0
    for j, names in enumerate(bvh.channels):
        position = {}
        for name in names:
            values = bvh.frames[:, column]
            column += 1
            axis = name[0].upper()
            if name.lower().endswith("position"):
                position["XYZ".index(axis)] = values
            else:
                # channels compose in file order: R = R_first * R_second * R_third
                rotations[:, j] = q_mul(rotations[:, j], q_axis_angle(_AXES[axis], np.radians(values)))
        for i, values in position.items():
            translations[:, j, i] = values
    # hemisphere-continuous, so slerp between frames takes the short way
    for f in range(1, n):
        flip = np.sum(rotations[f] * rotations[f - 1], axis=-1) < 0
        rotations[f, flip] *= -1.0
    return rotations, translations


def fk(bvh, rotations, translations, scale=0.01):
    """World positions (N, J, 3) and rotation matrices (N, J, 3, 3) in Blender's frame
    (metres with the default `scale` for centimetre BVH), and the end sites (N, J, 3) (NaN where none)."""
    n, count = rotations.shape[:2]
    local = q_to_matrix(rotations)
    world_r = np.empty((n, count, 3, 3))
    world_p = np.empty((n, count, 3))
    for j, p in enumerate(bvh.parents):
        if p < 0:
            world_r[:, j] = local[:, j]
            world_p[:, j] = translations[:, j]
        else:
            world_r[:, j] = world_r[:, p] @ local[:, j]
            world_p[:, j] = world_p[:, p] + np.einsum("nij,nj->ni", world_r[:, p], translations[:, j])
    ends = np.full((n, count, 3), np.nan)
    for j, offset in bvh.end_sites.items():
        ends[:, j] = world_p[:, j] + world_r[:, j] @ offset
    m = _TO_BLENDER
    return (scale * world_p @ m.T, m @ world_r @ m.T, scale * ends @ m.T)


# ---------------------------------------------------------------------------------------
# The performance: a T-pose, then BVH excerpts
# ---------------------------------------------------------------------------------------


@dataclass
class Excerpt:
    """Frames first..last (0-based, inclusive) of a BVH file, its B press at `stroke_frame`."""

    path: pathlib.Path
    first: int
    last: int
    stroke_frame: int


def pn_excerpts(names=None, data=DATA, margin=0):
    """Excerpts of the PN gestures from their annotated phases: `ready` - margin .. `relax` + margin,
    the B press at `emphasis` (1-based frames in phases.json)."""
    phases = json.loads((pathlib.Path(data) / "phases.json").read_text())
    out = []
    for name in names or sorted(phases):
        info = phases[name]
        count = int(info["frames"])
        p = info["phases"]
        first = max(0, p["ready"]["frame"] - 1 - margin)
        last = min(count - 1, p["relax"]["frame"] - 1 + margin)
        out.append(Excerpt(pathlib.Path(data) / name, first, last, p["emphasis"]["frame"] - 1))
    return out


def whole_file(path, stroke_frame=None):
    """An excerpt of a whole BVH file a user gives: its B press at `stroke_frame` (0-based),
    by default where the right wrist is highest (the stroke of most gestures), PN names."""
    bvh = read_bvh(path)
    if stroke_frame is None:
        positions, _r, _e = fk(bvh, *bvh_local_channels(bvh))
        stroke_frame = int(np.argmax(positions[:, bvh.index(PN_NAMES.wrist["R"]), 2]))
    if not 0 <= stroke_frame < len(bvh.frames):
        raise ValueError(f"{pathlib.Path(path).name}: stroke frame {stroke_frame} is outside 0..{len(bvh.frames) - 1}")
    return Excerpt(pathlib.Path(path), 0, len(bvh.frames) - 1, int(stroke_frame))


@dataclass
class _Piece:
    t0: float
    t1: float
    kind: str                    # "hold", "blend", "clip"
    a: tuple = None              # (rotations (J, 4), translations (J, 3)) for hold / blend start
    b: tuple = None              # blend end
    clip: int = -1               # index into Performance.clips


@dataclass
class Demonstration:
    excerpt: int
    t_start: float               # A press (record start)
    t_stroke: float              # B press
    t_stop: float                # A press (record stop)


class Performance:
    """The whole take's motion as a function of time (s), from BVH excerpts of one skeleton."""

    def __init__(self, excerpts, names=PN_NAMES, tpose_s=TPOSE_S, blend_s=BLEND_S, tpose_droop_deg=0.0):
        if not excerpts:
            raise ValueError("a performance needs at least one excerpt")
        self.names = names
        self.tpose_droop_deg = float(tpose_droop_deg)
        self.excerpts = list(excerpts)
        self.bvhs = [read_bvh(e.path) for e in self.excerpts]
        self.bvh = self.bvhs[0]
        for other in self.bvhs[1:]:
            if other.names != self.bvh.names:
                raise ValueError(f"{other.path.name} has another hierarchy than {self.bvh.path.name}")
        self.clips = [bvh_local_channels(b) for b in self.bvhs]
        self.pieces, self.demonstrations = [], []
        first_rot, first_trans = self._clip_frame(0, self.excerpts[0].first)
        tpose = self._tpose(first_rot, first_trans)
        self.pieces.append(_Piece(0.0, tpose_s, "hold", a=tpose))
        t = tpose_s
        previous = tpose
        for i, e in enumerate(self.excerpts):
            start = self._clip_frame(i, e.first)
            self.pieces.append(_Piece(t, t + blend_s, "blend", a=previous, b=start))
            t += blend_s
            frame_time = self.bvhs[i].frame_time
            duration = (e.last - e.first) * frame_time
            self.pieces.append(_Piece(t, t + duration, "clip", clip=i))
            self.demonstrations.append(Demonstration(i, t + 0.05, t + (e.stroke_frame - e.first) * frame_time,
                                                     t + duration - 0.05))
            t += duration
            previous = self._clip_frame(i, e.last)
        self.pieces.append(_Piece(t, t + 0.3, "hold", a=previous))
        self.duration = t + 0.3
        self.t_home = HOME_S
        self.tpose_window = (HOME_S - 1.0, HOME_S)

    def _clip_frame(self, i, frame):
        rot, trans = self.clips[i]
        return rot[frame].copy(), trans[frame].copy()

    def _tpose(self, rotations, translations):
        """The BVH rest pose standing where the first frame stands, turned to its heading;
        with `tpose_droop_deg`, both arms that far below horizontal (a sloppy T-pose)."""
        rest_rot = np.tile([1.0, 0.0, 0.0, 0.0], (len(self.bvh.names), 1))
        rest_trans = self.bvh.offsets.copy()
        hips = self.bvh.index(self.names.hips)
        chain = []
        j = hips
        while j >= 0:
            chain.append(j)
            j = self.bvh.parents[j]
        for j in chain:  # the root(s) above the hips keep their place, the hips their position
            rest_trans[j] = translations[j]
        for j in chain[1:]:
            rest_rot[j] = rotations[j]
        # heading of the hips about BVH Y: where its +Z (forward) points
        world = np.eye(3)
        for j in reversed(chain):
            world = world @ q_to_matrix(rotations[j])
        forward = world @ np.array([0.0, 0.0, 1.0])
        above = np.eye(3)
        for j in reversed(chain[1:]):
            above = above @ q_to_matrix(rotations[j])
        yaw = math.atan2(forward[0], forward[2])
        want = np.array([[math.cos(yaw), 0.0, math.sin(yaw)], [0.0, 1.0, 0.0], [-math.sin(yaw), 0.0, math.cos(yaw)]])
        rest_rot[hips] = matrix_to_q(above.T @ want)
        for side, sign in (("L", -1.0), ("R", 1.0)):
            # BVH axes: the left arm lies along +X, forward is +Z; down is a turn about Z
            rest_rot[self.joint(f"shoulder.{side}")] = q_axis_angle((0.0, 0.0, 1.0),
                                                                     sign * math.radians(self.tpose_droop_deg))
        return rest_rot, rest_trans

    def rest_fk(self):
        """The skeleton's rest pose (its true proportions, a straight T-pose), Blender frame."""
        count = len(self.bvh.names)
        return fk(self.bvh, np.tile([1.0, 0.0, 0.0, 0.0], (1, count, 1)), self.bvh.offsets[None])

    def local_pose(self, t):
        """Local rotations (N, J, 4) and translations (N, J, 3) (BVH axes, units) at times t."""
        t = np.atleast_1d(np.asarray(t, float))
        count = len(self.bvh.names)
        rot = np.empty((len(t), count, 4))
        trans = np.empty((len(t), count, 3))
        done = np.zeros(len(t), bool)
        for piece in self.pieces:
            inside = (~done) & (t >= piece.t0) & ((t < piece.t1) | (piece is self.pieces[-1]))
            if not np.any(inside):
                continue
            done |= inside
            ti = t[inside]
            if piece.kind == "hold":
                rot[inside], trans[inside] = piece.a[0], piece.a[1]
            elif piece.kind == "blend":
                s = minimum_jerk((ti - piece.t0) / (piece.t1 - piece.t0))
                a_rot, b_rot = np.broadcast_to(piece.a[0], (len(ti),) + piece.a[0].shape), \
                    np.broadcast_to(piece.b[0], (len(ti),) + piece.b[0].shape)
                rot[inside] = q_slerp(a_rot, b_rot, np.repeat(s[:, None], count, axis=1))
                trans[inside] = piece.a[1] + s[:, None, None] * (piece.b[1] - piece.a[1])
            else:
                e, bvh = self.excerpts[piece.clip], self.bvhs[piece.clip]
                clip_rot, clip_trans = self.clips[piece.clip]
                u = e.first + (ti - piece.t0) / bvh.frame_time
                k = np.clip(np.floor(u).astype(int), e.first, e.last)
                k1 = np.minimum(k + 1, e.last)
                w = np.clip(u - k, 0.0, 1.0)
                rot[inside] = q_slerp(clip_rot[k], clip_rot[k1], np.repeat(w[:, None], count, axis=1))
                trans[inside] = clip_trans[k] + w[:, None, None] * (clip_trans[k1] - clip_trans[k])
        rot[~done], trans[~done] = self.pieces[-1].a[0], self.pieces[-1].a[1]
        return rot, trans

    def fk(self, t):
        """(positions (N, J, 3), rotations (N, J, 3, 3), end sites (N, J, 3)) in Blender's frame."""
        return fk(self.bvh, *self.local_pose(t))

    def joint(self, role):
        """The source joint index of a role: 'hips', 'neck', 'head', 'shoulder.L', 'elbow.R', 'wrist.L'."""
        base, _, side = role.partition(".")
        name = getattr(self.names, base)
        return self.bvh.index(name[side] if side else name)


# ---------------------------------------------------------------------------------------
# What the devices measure on the source
# ---------------------------------------------------------------------------------------


def finger_segments(positions, rotations, ends, bvh, names, side, finger):
    """A source finger's proximal phalanx in the hand's frame (N, 3) and its three phalanx
    vectors [(N, 3)] x 3 (the third to the end site, the fingertip)."""
    j1, j2, j3 = (bvh.index(n) for n in names.finger_joints(side, finger))
    hand = bvh.index(names.wrist[side])
    segments = [positions[:, j2] - positions[:, j1], positions[:, j3] - positions[:, j2],
                ends[:, j3] - positions[:, j3]]
    proximal_in_hand = np.einsum("nji,nj->ni", rotations[:, hand], segments[0])
    return proximal_in_hand, segments


def source_curl(performance, fk_result, side, finger, rest=None):
    """The source finger's curl (N,) 0..1 (its flexion over a fist's) from an FK result
    (positions, rotations, end sites); `rest`: `performance.rest_fk()`, computed if None."""
    rest_p, rest_r, rest_e = rest if rest is not None else performance.rest_fk()
    now = finger_segments(*fk_result, performance.bvh, performance.names, side, finger)
    at_rest = finger_segments(rest_p, rest_r, rest_e, performance.bvh, performance.names, side, finger)
    return np.clip(flexion_from_segments(*now, *at_rest) / math.radians(FIST_FLEXION_DEG[finger]), 0.0, 1.0)


def source_curls(performance, t):
    """Ideal glove readings {side: (N, 5)} 0..1 (thumb..pinky) of the source at times t."""
    result, rest = performance.fk(t), performance.rest_fk()
    return {side: np.stack([source_curl(performance, result, side, f, rest) for f in FINGERS], axis=-1)
            for side in SIDES}


def flexion_from_segments(proximal_in_hand, segments, proximal_in_hand_rest, segments_rest):
    """The flexion measure shared by source and rig (rad): how far the proximal phalanx turned
    in the hand's frame plus how much each of the two finger joints bent, against rest."""
    first = angle_between(proximal_in_hand, proximal_in_hand_rest)
    bends = [angle_between(a, b) - angle_between(a0, b0) for (a, b), (a0, b0) in
             zip(((segments[0], segments[1]), (segments[1], segments[2])),
                 ((segments_rest[0], segments_rest[1]), (segments_rest[1], segments_rest[2])))]
    return first + np.maximum(bends[0], 0.0) + np.maximum(bends[1], 0.0)


def _tracker_offsets_local():
    return {part: np.array(v, float) for part, v in TRACKER_OFFSET.items()}


def _mounting_matrix(part):
    axis, angle = TRACKER_MOUNTING[part]
    return q_to_matrix(q_axis_angle(axis, angle))


def tracker_poses(performance, t):
    """Noise-free tracker readings {part: (positions (N, 3), rotation matrices (N, 3, 3))}."""
    p, r, _e = performance.fk(t)
    offsets = _tracker_offsets_local()
    out = {}
    for part, role in TRACKER_JOINT.items():
        j = performance.joint(role)
        out[part] = (p[:, j] + np.einsum("nij,j->ni", r[:, j], offsets[part]), r[:, j] @ _mounting_matrix(part))
    return out


def setup_sheet(rng):
    """The marker set-up sheet of the header: from each hand tracker to its wrist, in the
    tracker's frame, as measured by hand (with SETUP_SHEET_ERROR_M per axis)."""
    out = {}
    for part in ("hand.L", "hand.R"):
        true = -(_mounting_matrix(part).T @ _tracker_offsets_local()[part])
        out[part] = [round(float(v), 6) for v in true + rng.normal(0.0, SETUP_SHEET_ERROR_M, 3)]
    return out


# ---------------------------------------------------------------------------------------
# Independent encoders (not the project's)
# ---------------------------------------------------------------------------------------

CRC16_CCITT_FALSE = crc.Calculator(crc.Configuration(width=16, polynomial=0x1021, init_value=0xFFFF,
                                                     final_xor_value=0x0000, reverse_input=False,
                                                     reverse_output=False))


def vmc_bundle(t_device, poses):
    """One VMC datagram by python-osc: ``/VMC/Ext/T`` then a ``/VMC/Ext/Tra/Pos`` per tracker
    {serial: (Blender position (3,), Blender rotation matrix (3, 3))}, in Unity's frame."""
    bundle = OscBundleBuilder(IMMEDIATELY)
    msg = OscMessageBuilder("/VMC/Ext/T")
    msg.add_arg(float(t_device), "f")
    bundle.add_content(msg.build())
    m = _UNITY_TO_BLENDER
    for serial, (position, rotation) in poses.items():
        unity_p = m.T @ position                  # m is orthogonal: Unity = m^-1 @ Blender
        unity_q = matrix_to_q(m.T @ rotation @ m)
        msg = OscMessageBuilder("/VMC/Ext/Tra/Pos")
        msg.add_arg(serial, "s")
        for v in (unity_p[0], unity_p[1], unity_p[2], unity_q[1], unity_q[2], unity_q[3], unity_q[0]):
            msg.add_arg(float(v), "f")
        bundle.add_content(msg.build())
    return bundle.build().dgram


def mdv1_glove_frame(hand, seq, t_dev_us, adc):
    """One MDV1 type-2 glove frame (README: ver | type | hand | seq | t_dev_us | u16 ADC...),
    CRC by PyPI ``crc``, COBS by PyPI ``cobs``, 0x00-terminated."""
    body = struct.pack("<BBBHI", 1, 2, hand, seq & 0xFFFF, t_dev_us & 0xFFFFFFFF)
    body += struct.pack(f"<{len(adc)}H", *adc)
    framed = body + struct.pack("<H", CRC16_CCITT_FALSE.checksum(body))
    return cobs.cobs.encode(framed) + b"\x00"


# devices.md §1: B0 bit0 Left, 1 Right, 2 Down, 3 Up, 4 Plus; B1 bit0 Two, 1 One, 2 B, 3 A, 4 Minus, 7 Home.
_WIIMOTE_BITS = {"a": (1, 0x08), "b": (1, 0x04), "home": (1, 0x80), "plus": (0, 0x10), "minus": (1, 0x10)}


def wiimote_report(pressed, accel_raw):
    """A 0x31 report (buttons + accelerometer) packed from devices.md §1."""
    b = [0, 0]
    for name in pressed:
        byte, bit = _WIIMOTE_BITS[name]
        b[byte] |= bit
    x, y, z = (int(v) for v in accel_raw)
    b[0] |= (x & 3) << 5
    b[1] |= ((y >> 1) & 1) << 5 | ((z >> 1) & 1) << 6
    return struct.pack(">BBBBBB", 0x31, b[0], b[1], (x >> 2) & 0xFF, (y >> 2) & 0xFF, (z >> 2) & 0xFF)


def wiimote_calibration_block(zero, one, spare=0x40):
    """The 10-byte EEPROM accelerometer calibration (WiiBrew): high bytes, low bits ``--XXYYZZ``,
    byte 8 `spare` (0x40 in WiiBrew's dump), byte 9 = (sum of bytes 0-8 + 0x55) & 0xFF."""
    def part(v):
        return [v[0] >> 2, v[1] >> 2, v[2] >> 2, (v[0] & 3) << 4 | (v[1] & 3) << 2 | (v[2] & 3)]
    body = bytes(part(zero) + part(one) + [spare])
    return body + bytes([(sum(body) + 0x55) & 0xFF])


# ---------------------------------------------------------------------------------------
# The take
# ---------------------------------------------------------------------------------------


@dataclass
class IndependentTake:
    """A written take and what the truth needs: the performance, the clocks, the timeline."""

    path: pathlib.Path
    performance: Performance
    seed: int
    first_host_ns: int           # the first sample's t_host_ns (a replay's time zero)
    latency_mean_ns: float       # the trackers' mean transport latency
    dropped: dict                # part -> tracker samples not delivered
    metadata: dict

    def host_to_performance(self, t_host_ns):
        """Performance time (s) of the body a tracker sample stamped `t_host_ns` shows."""
        return (np.asarray(t_host_ns, float) - T0_NS - self.latency_mean_ns) / 1e9

    def truth(self, t):
        """The source at performance times t: FK {positions, rotations, ends} (Blender frame)."""
        p, r, e = self.performance.fk(t)
        return {"positions": p, "rotations": r, "ends": e}


def _latencies(rng, n):
    return LATENCY_NS + np.minimum(rng.exponential(JITTER_NS, n), 4 * JITTER_NS).astype(np.int64)


def _dropout_mask(rng, parts, times_s):
    """{part: (N,) True where the sample is lost}: single drops and occlusion bursts, never in
    the T-pose the calibration reads."""
    out = {}
    duration = float(times_s[-1]) if len(times_s) else 0.0
    for part in parts:
        lost = rng.random(len(times_s)) < DROP_PROBABILITY
        for _ in range(rng.poisson(BURSTS_PER_S[part] * duration)):
            start = rng.uniform(TPOSE_S, max(TPOSE_S, duration))
            lost |= (times_s >= start) & (times_s < start + rng.uniform(*BURST_S))
        lost &= times_s >= TPOSE_S
        out[part] = lost
    return out


def _tracker_samples(performance, rng, decoder, parts=tuple(TRACKER_JOINT)):
    n = int(performance.duration * TRACKER_HZ)
    times = np.arange(n) / TRACKER_HZ
    poses = {part: pose for part, pose in tracker_poses(performance, times).items() if part in parts}
    lost = _dropout_mask(rng, poses, times)
    latency = _latencies(rng, n)
    t_device = VMC_DEVICE_T0 + times * (1.0 + CLOCK_DRIFT)
    noisy = {}
    for part, (p, r) in poses.items():
        wobble = q_to_matrix(q_axis_angle(rng.normal(size=(n, 3)) + 1e-12,
                                          np.abs(rng.normal(0.0, ROTATION_NOISE_RAD * math.sqrt(3), n))))
        noisy[part] = (p + rng.normal(0.0, POSITION_NOISE_M, (n, 3)), wobble @ r)
    samples = []
    for i in range(n):
        frame = {VMC_SERIALS[part]: (noisy[part][0][i], noisy[part][1][i]) for part in poses if not lost[part][i]}
        if not frame:
            continue
        host = T0_NS + int(round(times[i] * 1e9)) + int(latency[i])
        samples += decoder.decode(vmc_bundle(t_device[i], frame), host)
    dropped = {part: int(np.count_nonzero(m)) for part, m in lost.items()}
    return samples, float(latency.mean()), dropped


def mdv1_imu_bundle(seq, t_dev_us, readings):
    """One MDV1 type-1 IMU bundle (README: ver | type | seq | t_dev_us | mask | per sensor
    id, q int16 x4 Q14 w x y z, status), CRC by PyPI ``crc``, COBS by PyPI ``cobs``.
    `readings`: {sensor id: (w, x, y, z)}, all with accuracy 3."""
    mask = 0
    for sensor_id in readings:
        mask |= 1 << sensor_id
    body = struct.pack("<BBHIB", 1, 1, seq & 0xFFFF, t_dev_us & 0xFFFFFFFF, mask)
    for sensor_id in sorted(readings):
        q = np.clip(np.rint(np.asarray(readings[sensor_id], float) * 16384.0), -32768, 32767).astype(int)
        body += struct.pack("<BhhhhB", sensor_id, *q.tolist(), 3)
    framed = body + struct.pack("<H", CRC16_CCITT_FALSE.checksum(body))
    return cobs.cobs.encode(framed) + b"\x00"


def vest_mountings():
    """{sensor id: (joint role, mounting matrix)}: sensor = segment * mounting (world). The
    spine sensor is worn flat on the lower back, its +X pointing forward (the MDV1 heading
    convention), tilted 0.5 rad about that axis; the others sit at odd angles."""
    forward_x = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])   # sensor X -> -Y (forward)
    return {
        0: ("hips", forward_x @ q_to_matrix(q_axis_angle((1.0, 0.0, 0.0), 0.5))),
        1: ("head", q_to_matrix(q_axis_angle((0.2, 1.0, -0.4), 1.9))),
        3: ("shoulder.R", q_to_matrix(q_axis_angle((1.0, -0.3, 0.5), -2.4))),
        5: ("elbow.R", q_to_matrix(q_axis_angle((0.1, 0.9, 0.9), 0.7))),
        7: ("wrist.R", q_to_matrix(q_axis_angle((-0.6, 0.2, 1.0), 2.8))),
    }


VEST_IMU_WORLD_YAW = math.radians(47.0)   # the IMUs' world is turned about up against the capture space
VEST_HZ = 100
IMU_NOISE_RAD = math.radians(0.2)


def _vest_samples(performance, rng):
    """The paper's five-sensor vest (spine, head, right arm) at 100 Hz through MDV1 bundles."""
    n = int(performance.duration * VEST_HZ)
    times = np.arange(n) / VEST_HZ + 0.0023
    _p, rotations, _e = performance.fk(times)
    imu_world = _yaw_matrix(-VEST_IMU_WORLD_YAW)
    readings = {}
    for sensor_id, (role, mounting) in vest_mountings().items():
        wobble = q_to_matrix(q_axis_angle(rng.normal(size=(n, 3)) + 1e-12,
                                          np.abs(rng.normal(0.0, IMU_NOISE_RAD * math.sqrt(3), n))))
        readings[sensor_id] = matrix_to_q(wobble @ imu_world @ rotations[:, performance.joint(role)] @ mounting)
    parser = mdv1.Mdv1Parser("vest")
    latency = 3_000_000 + rng.integers(0, 600_000, n)
    samples = []
    for i in range(n):
        t_dev_us = 9_000_000 + int(round(times[i] * (1.0 + CLOCK_DRIFT) * 1e6))
        host = T0_NS + int(round(times[i] * 1e9)) + int(latency[i])
        wire = mdv1_imu_bundle(i, t_dev_us, {k: v[i] for k, v in readings.items()})
        samples += parser.feed(wire, host)
    if parser.stats.malformed:
        raise AssertionError(f"the MDV1 parser refused {parser.stats.malformed} IMU bundles: {parser.stats.last_error}")
    return samples


def _glove_samples(performance, rng):
    n = int(performance.duration * GLOVE_HZ)
    times = np.arange(n) / GLOVE_HZ + 0.0041
    curls = source_curls(performance, times)
    calibration = FingerCalibration(GLOVE_OPEN_ADC, GLOVE_FIST_ADC)
    parser = mdv1.Mdv1Parser("glove", glove_calibrations={"glove.L": calibration, "glove.R": calibration})
    open_adc, fist_adc = np.array(GLOVE_OPEN_ADC, float), np.array(GLOVE_FIST_ADC, float)
    latency = 5_000_000 + rng.integers(0, 800_000, n)
    samples = []
    for hand, side in ((0, "L"), (1, "R")):
        adc = open_adc + curls[side] * (fist_adc - open_adc) + rng.normal(0.0, GLOVE_ADC_NOISE, curls[side].shape)
        adc = np.clip(np.rint(adc), 0, 4095).astype(int)
        for i in range(n):
            t_dev_us = GLOVE_DEVICE_T0_US + int(round(times[i] * (1.0 + CLOCK_DRIFT) * 1e6))
            host = T0_NS + int(round(times[i] * 1e9)) + int(latency[i]) + hand * 150_000
            samples += parser.feed(mdv1_glove_frame(hand, i, t_dev_us, adc[i].tolist()), host)
    if parser.stats.malformed:
        raise AssertionError(f"the MDV1 parser refused {parser.stats.malformed} glove frames: "
                             f"{parser.stats.last_error}")
    return samples


def _button_timeline(performance):
    presses = [(performance.t_home, "home")]
    for d in performance.demonstrations:
        presses += [(d.t_start, "a"), (d.t_stroke, "b"), (d.t_stop, "a")]
    return presses


def _wiimote_samples(performance, rng):
    n = int(performance.duration * WIIMOTE_HZ)
    times = np.arange(n) / WIIMOTE_HZ + 0.0017
    state = [set() for _ in range(n)]
    for t_press, button in _button_timeline(performance):
        for i in np.nonzero((times >= t_press) & (times < t_press + PRESS_S))[0]:
            state[i].add(button)
    # an accelerometer in the left hand feels the hand's acceleration plus the reaction to gravity
    p, r, _e = performance.fk(times)
    hand = performance.joint("wrist.L")
    dt = 1.0 / WIIMOTE_HZ
    accel = np.zeros((n, 3))
    accel[1:-1] = (p[2:, hand] - 2 * p[1:-1, hand] + p[:-2, hand]) / (dt * dt)
    felt = np.einsum("nji,nj->ni", r[:, hand], (accel + [0.0, 0.0, 9.81]) / 9.81)
    zero, one = np.array(WIIMOTE_ZERO, float), np.array(WIIMOTE_ONE_G, float)
    raw = np.clip(np.rint(zero + felt * (one - zero) + rng.normal(0.0, 0.7, felt.shape)), 0, 1023).astype(int)
    parser = wiimote.WiimoteParser("wiimote")
    parser.calibration = wiimote.parse_calibration(wiimote_calibration_block(WIIMOTE_ZERO, WIIMOTE_ONE_G))
    latency = 4_000_000 + rng.integers(0, 3_000_000, n)
    samples = []
    for i in range(n):
        host = T0_NS + int(round(times[i] * 1e9)) + int(latency[i])
        _decoded, out = parser.parse(wiimote_report(sorted(state[i]), raw[i]), host)
        samples += out
    return samples


def _sources(suit="trackers"):
    axes = takefile.AXES
    vest = [{"name": "vest", "type": "mdv1", "settings": {"port": "/dev/ttyACM0", "baud": 115200,
                                                          "body_parts": {str(k): v for k, v in
                                                                         mdv1.DEFAULT_BODY_PARTS.items()}},
             "units": "m", "axes": axes}] if suit == "vest" else []
    return vest + [
        {"name": "vmc", "type": "vmc", "settings": {"address": "127.0.0.1", "port": 39539,
                                                     "mapping": {f"tracker:{s}": p for p, s in VMC_SERIALS.items()}},
         "units": "m", "axes": axes},
        {"name": "glove", "type": "mdv1", "settings": {"port": "/dev/ttyACM1", "baud": 115200}, "units": "m",
         "axes": axes},
        {"name": "wiimote", "type": "wiimote", "settings": {"held": "left hand"}, "units": "m", "axes": axes},
    ]


def write_take(path, excerpts=None, *, seed=0, names=PN_NAMES, tpose_droop_deg=0.0, suit="trackers"):
    """Perform `excerpts` (default: every PN gesture, `pn_excerpts()`) and record the take
    at `path` through independent encoders and the device layer's parsers and TakeWriter;
    `tpose_droop_deg` holds the calibration T-pose with the arms that far down. `suit`:
    'trackers' (the paper's four) or 'vest' (the five-IMU vest and a head position tracker)."""
    if suit not in ("trackers", "vest"):
        raise ValueError(f"unknown suit {suit!r}: 'trackers' or 'vest'")
    performance = Performance(excerpts or pn_excerpts(), names, tpose_droop_deg=tpose_droop_deg)
    rng = np.random.default_rng([seed, GENERATOR_VERSION, 0 if suit == "trackers" else 1])
    decoder = vmc.VmcDecoder("vmc", {f"tracker:{s}": p for p, s in VMC_SERIALS.items()})
    parts = tuple(TRACKER_JOINT) if suit == "trackers" else ("head",)
    trackers, latency_mean, dropped = _tracker_samples(performance, rng, decoder, parts)
    if decoder.malformed:
        raise AssertionError(f"the VMC decoder refused {decoder.malformed} messages of python-osc's bundles")
    samples = trackers + _glove_samples(performance, rng) + _wiimote_samples(performance, rng)
    if suit == "vest":
        samples += _vest_samples(performance, rng)
    samples.sort(key=lambda s: s.t_host_ns)
    metadata = {
        "generator": GENERATOR, "generator_version": GENERATOR_VERSION, "seed": seed, "suit": suit,
        "tpose_arm_droop_deg": performance.tpose_droop_deg,
        "source_motion": [{"file": e.path.name, "frames": [e.first, e.last], "stroke_frame": e.stroke_frame}
                          for e in performance.excerpts],
        "tracker_point_offsets": setup_sheet(rng),
        "buttons": {"calibrate": "home", "record": "a", "stroke": "b"},
        "calibration": {"tpose_window_ns": [T0_NS + int(performance.tpose_window[0] * 1e9),
                                            T0_NS + int(performance.tpose_window[1] * 1e9)]},
        "noise": {"position_m_per_axis": POSITION_NOISE_M, "rotation_deg_per_axis": math.degrees(ROTATION_NOISE_RAD),
                  "drop_probability": DROP_PROBABILITY, "latency_ms": LATENCY_NS / 1e6,
                  "jitter_ms": JITTER_NS / 1e6, "clock_drift_ppm": CLOCK_DRIFT * 1e6,
                  "setup_sheet_error_m_per_axis": SETUP_SHEET_ERROR_M},
        "dropped_tracker_samples": dropped,
    }
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = takefile.TakeWriter(path, _sources(suit), metadata, overwrite=True, fsync=False, flush_interval_s=3600.0)
    try:
        for sample in samples:
            writer.append(sample)
    finally:
        writer.close()
    return IndependentTake(path, performance, seed, int(samples[0].t_host_ns), latency_mean, dropped, metadata)


# ---------------------------------------------------------------------------------------
# The body ratio (eq. 1, measured from the two skeletons) and the comparison
# ---------------------------------------------------------------------------------------


@dataclass
class RigGeometry:
    """What the comparison needs of the rig's rest (armature space, metres): its T-pose
    shoulders and wrists (arms made horizontal when the rest is an A-pose), its head rest
    rotation, and the finger rest directions."""

    shoulder: dict               # side -> (3,)
    wrist_tpose: dict            # side -> (3,) the wrist with the arm horizontal
    head_rest: np.ndarray        # (3, 3)
    finger_rest: dict            # (side, finger) -> (proximal in hand (3,), [3 segment directions])
    floor_z: float = 0.0         # the lowest point of the rest pose (the soles)


@dataclass
class BodyRatio:
    """The truth's scaling: source (Blender frame) -> rig armature space."""

    yaw: np.ndarray              # (3, 3) turns the source's T-pose facing onto the rig's
    source_floor: np.ndarray     # floor point under the source's shoulder midpoint at T-pose
    rig_floor: np.ndarray        # the same on the rig
    body: float                  # rig / source shoulder height
    hands: dict                  # side -> eq. 1 scale |e^v - p^v| / |e - p|


def body_ratio(performance, rig):
    """Eq. 1 from the two skeletons: the source's proportions from its rest pose (a straight
    T-pose, whatever the performed one was), where it stood and faced from the performed
    T-pose; the rig's from its bones."""
    rest, _r, _e = performance.rest_fk()
    sh = {s: rest[0, performance.joint(f"shoulder.{s}")] for s in SIDES}
    wr = {s: rest[0, performance.joint(f"wrist.{s}")] for s in SIDES}
    rest_centre = 0.5 * (sh["L"] + sh["R"])
    p, _r, _e = performance.fk([0.5 * (performance.tpose_window[0] + performance.tpose_window[1])])
    stood = {s: p[0, performance.joint(f"shoulder.{s}")] for s in SIDES}
    centre = 0.5 * (stood["L"] + stood["R"])
    rig_centre = 0.5 * (rig.shoulder["L"] + rig.shoulder["R"])
    across, rig_across = stood["L"] - stood["R"], rig.shoulder["L"] - rig.shoulder["R"]
    yaw = math.atan2(rig_across[1], rig_across[0]) - math.atan2(across[1], across[0])
    hands = {s: float(np.linalg.norm(rig.wrist_tpose[s] - rig_centre) / np.linalg.norm(wr[s] - rest_centre))
             for s in SIDES}
    return BodyRatio(_yaw_matrix(yaw), centre * [1.0, 1.0, 0.0], rig_centre * [1.0, 1.0, 0.0],
                     float(rig_centre[2] / rest_centre[2]), hands)


def expected_hands(ratio, positions, performance):
    """Where eq. 1 puts each rig wrist {side: (N, 3)}: the source's wrist relative to its
    shoulder-height spine point (the shoulders' midpoint), scaled by the hand's factor, around
    that point carried over into the rig's space at the body ratio."""
    centre = 0.5 * (positions[:, performance.joint("shoulder.L")] + positions[:, performance.joint("shoulder.R")])
    rig_centre = ratio.rig_floor + ratio.body * (centre - ratio.source_floor) @ ratio.yaw.T
    out = {}
    for s in SIDES:
        wrist = positions[:, performance.joint(f"wrist.{s}")]
        out[s] = rig_centre + ratio.hands[s] * (wrist - centre) @ ratio.yaw.T
    return out


@dataclass
class RigFrames:
    """The rig as Blender posed it, per frame (armature space): joint heads {role: (N, 3)},
    world rotations {role: (N, 3, 3)}, and the performance time (s) of each frame."""

    t: np.ndarray
    heads: dict
    rotations: dict
    lowest_z: np.ndarray = None  # (N,) the lowest bone head or tail of the whole rig


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def compare(take, rig, frames, *, elbow_min_bend_deg=20.0, reach_margin_m=0.002, floor_margin_m=0.01):
    """Errors of the rig's frames against the source's own FK, scaled by the body ratio.

    hand_error_mm (every hand frame, both sides), hand_error_mm_reachable (frames whose
    target is within the rig's arm from the rig's own shoulder, `reach_margin_m` inside),
    hand_unreachable_share (the others), elbow_deg (plane normals; frames where both
    source and rig bend the elbow > `elbow_min_bend_deg`), trunk_deg (hips -> neck direction),
    trunk_lean_error_deg (|lean from vertical| difference), head_deg (orientation change from
    the T-pose), finger_error (|curl| difference, units of a fist), feet_below_floor_frames
    (frames where any bone of the rig is `floor_margin_m` below its rest pose's soles).
    """
    perf = take.performance
    ratio = body_ratio(perf, rig)
    truth = take.truth(frames.t)
    pos, rot = truth["positions"], truth["rotations"]
    targets = expected_hands(ratio, pos, perf)
    yaw = ratio.yaw
    hand_err, reachable, elbow, per_side = [], [], [], {}
    for s in SIDES:
        wrist = frames.heads[f"hand.{s}"]
        err = np.linalg.norm(wrist - targets[s], axis=-1)
        hand_err.append(err)
        per_side[s] = err * 1000.0
        upper = np.linalg.norm(frames.heads[f"forearm.{s}"][0] - frames.heads[f"upper_arm.{s}"][0])
        lower = np.linalg.norm(wrist[0] - frames.heads[f"forearm.{s}"][0])
        distance = np.linalg.norm(targets[s] - frames.heads[f"upper_arm.{s}"], axis=-1)
        reachable.append((distance <= upper + lower - reach_margin_m)
                         & (distance >= abs(upper - lower) + reach_margin_m))
        src = [pos[:, perf.joint(f"{j}.{s}")] @ yaw.T for j in ("shoulder", "elbow", "wrist")]
        dst = [frames.heads[f"{r}.{s}"] for r in ("upper_arm", "forearm", "hand")]
        n_src = np.cross(src[1] - src[0], src[2] - src[1])
        n_dst = np.cross(dst[1] - dst[0], dst[2] - dst[1])
        bent = (np.degrees(angle_between(src[1] - src[0], src[2] - src[1])) > elbow_min_bend_deg) & \
               (np.degrees(angle_between(dst[1] - dst[0], dst[2] - dst[1])) > elbow_min_bend_deg)
        elbow.append(np.degrees(angle_between(n_src[bent], n_dst[bent])))
    hand_err = np.concatenate(hand_err) * 1000.0
    reachable = np.concatenate(reachable)
    elbow = np.concatenate(elbow)
    trunk_src = (pos[:, perf.joint("neck")] - pos[:, perf.joint("hips")]) @ yaw.T
    trunk_rig = frames.heads["neck"] - frames.heads["root"]
    trunk = np.degrees(angle_between(trunk_src, trunk_rig))
    up = np.array([0.0, 0.0, 1.0])
    lean = np.abs(np.degrees(angle_between(trunk_src, up)) - np.degrees(angle_between(trunk_rig, up)))
    _p0, r0, _e0 = perf.fk([0.5 * sum(perf.tpose_window)])
    head = perf.joint("head")
    src_turn = yaw @ (rot[:, head] @ r0[0, head].T) @ yaw.T
    rig_turn = frames.rotations["head"] @ rig.head_rest.T
    head_deg = np.degrees(rotation_angle(np.swapaxes(src_turn, -1, -2) @ rig_turn))
    finger = _finger_errors(take, rig, frames, truth)
    return {
        "frames": int(len(frames.t)),
        "hand_error_mm": hand_err,
        "hand_error_mm_reachable": hand_err[reachable],
        "hand_error_mm_by_side": per_side,
        "hand_unreachable_share": float(np.count_nonzero(~reachable)) / max(1, len(reachable)),
        "elbow_deg": elbow,
        "trunk_deg": trunk,
        "trunk_lean_error_deg": lean,
        "head_deg": head_deg,
        "finger_error": finger,
        "feet_below_floor_frames": (int(np.count_nonzero(frames.lowest_z < rig.floor_z - floor_margin_m))
                                    if frames.lowest_z is not None else None),
        "scale_factors": dict(ratio.hands, body=ratio.body),
    }


VEST_SEGMENTS = {"head": "head", "upper_arm.R": "shoulder.R", "forearm.R": "elbow.R", "hand.R": "wrist.R"}


def compare_segments(take, rig_rest, frames):
    """Orientation error (deg) of each vest segment: the rig bone's turn from its T-pose
    against the source segment's turn from the performed T-pose (yaw-aligned). `rig_rest`:
    {role: (3, 3)} the rig's T-pose world rotations (its rest, for a T-posed rig)."""
    perf = take.performance
    p, r, _e = perf.fk([0.5 * sum(perf.tpose_window)])
    truth = take.truth(frames.t)["rotations"]
    # the yaw that takes the performer's T-pose heading onto the rig's: from the shoulders
    across = p[0, perf.joint("shoulder.L")] - p[0, perf.joint("shoulder.R")]
    yaw = _yaw_matrix(-math.atan2(across[1], across[0]))
    out = {}
    for role, joint in VEST_SEGMENTS.items():
        j = perf.joint(joint)
        src = yaw @ (truth[:, j] @ r[0, j].T) @ yaw.T
        dst = frames.rotations[role] @ rig_rest[role].T
        out[role] = np.degrees(rotation_angle(np.swapaxes(src, -1, -2) @ dst))
    return out


def _finger_errors(take, rig, frames, truth):
    perf = take.performance
    result, rest = (truth["positions"], truth["rotations"], truth["ends"]), perf.rest_fk()
    errors = []
    for s in SIDES:
        for finger in FINGERS:
            if (s, finger) not in rig.finger_rest or f"{finger}_01.{s}" not in frames.rotations:
                continue
            source = source_curl(perf, result, s, finger, rest)
            dirs = [frames.rotations[f"{finger}_{k:02d}.{s}"][:, :, 1] for k in (1, 2, 3)]   # bone Y axes
            rig_prox = np.einsum("nji,nj->ni", frames.rotations[f"hand.{s}"], dirs[0])
            rest_prox, rest_dirs = rig.finger_rest[(s, finger)]
            rig_flex = flexion_from_segments(rig_prox, dirs, rest_prox[None], [d[None] for d in rest_dirs])
            errors.append(np.abs(rig_flex / math.radians(FIST_FLEXION_DEG[finger]) - source))
    return np.concatenate(errors) if errors else np.zeros(0)


def summary(result, prefix="independent_"):
    """The benchmark's keys of one comparison: medians, p95, max."""
    def stats(values):
        values = np.asarray(values, float)
        if not len(values):
            return float("nan"), float("nan"), float("nan")
        return float(np.median(values)), float(np.percentile(values, 95)), float(np.max(values))
    hand = stats(result["hand_error_mm"])
    out = {
        f"{prefix}hand_error_mm_median": hand[0], f"{prefix}hand_error_mm_p95": hand[1],
        f"{prefix}hand_error_mm_max": hand[2],
        f"{prefix}hand_error_mm_p99": float(np.percentile(result["hand_error_mm"], 99)),
        f"{prefix}hand_error_reachable_mm_median": stats(result["hand_error_mm_reachable"])[0],
        f"{prefix}hand_error_reachable_mm_p95": stats(result["hand_error_mm_reachable"])[1],
        f"{prefix}hand_error_reachable_mm_max": stats(result["hand_error_mm_reachable"])[2],
        f"{prefix}hand_error_mm_median_left": stats(result["hand_error_mm_by_side"]["L"])[0],
        f"{prefix}hand_error_mm_median_right": stats(result["hand_error_mm_by_side"]["R"])[0],
        f"{prefix}hand_unreachable_share": result["hand_unreachable_share"],
        f"{prefix}elbow_deg_median": stats(result["elbow_deg"])[0],
        f"{prefix}elbow_deg_p95": stats(result["elbow_deg"])[1],
        f"{prefix}trunk_deg_median": stats(result["trunk_deg"])[0],
        f"{prefix}trunk_lean_deg_max_error": stats(result["trunk_lean_error_deg"])[2],
        f"{prefix}head_deg_median": stats(result["head_deg"])[0],
        f"{prefix}head_deg_p95": stats(result["head_deg"])[1],
        f"{prefix}finger_error_median": stats(result["finger_error"])[0],
        f"{prefix}finger_error_p95": stats(result["finger_error"])[1],
        f"{prefix}feet_below_floor_frames": result["feet_below_floor_frames"],
        f"{prefix}frames": result["frames"],
    }
    return out


# ---------------------------------------------------------------------------------------
# Blender side: the rig's geometry and the recorded Actions (bpy imported lazily)
# ---------------------------------------------------------------------------------------


def _bone_map(obj):
    """{role: bone} from the armature's stored bone map (the spine's last bone under 'spine')."""
    out = {}
    for item in obj.data.demoblend_bone_map.roles:
        if item.bone:
            out[item.role] = item.bone
    return out


_MEASURED_ROLES = ("root", "neck", "head") + tuple(f"{r}.{s}" for s in SIDES for r in ("upper_arm", "forearm", "hand"))


def rig_geometry(obj):
    """The rig's `RigGeometry` from its rest bones as Blender holds them."""
    bones = obj.data.bones
    roles = _bone_map(obj)
    missing = [r for r in _MEASURED_ROLES if r not in roles and r != "neck"]
    if missing:
        raise ValueError(f"'{obj.name}': the bone map lacks {', '.join(missing)}")
    shoulder, wrist = {}, {}
    for s in SIDES:
        shoulder[s] = np.array(bones[roles[f"upper_arm.{s}"]].head_local)
        w = np.array(bones[roles[f"hand.{s}"]].head_local)
        arm = w - shoulder[s]
        level = arm * [1.0, 1.0, 0.0]
        wrist[s] = shoulder[s] + np.linalg.norm(arm) * level / np.linalg.norm(level)
    head_rest = np.array(bones[roles["head"]].matrix_local)[:3, :3]
    finger_rest = {}
    for s in SIDES:
        hand = np.array(bones[roles[f"hand.{s}"]].matrix_local)[:3, :3]
        for finger in FINGERS:
            names = [roles.get(f"{finger}_{k:02d}.{s}") for k in (1, 2, 3)]
            if not all(names):
                continue
            dirs = [np.array(bones[n].matrix_local)[:3, 1] for n in names]
            finger_rest[(s, finger)] = (hand.T @ dirs[0], dirs)
    floor = min(min(b.head_local[2], b.tail_local[2]) for b in bones)
    return RigGeometry(shoulder, wrist, head_rest, finger_rest, float(floor))


def _take_range(action):
    value = action.get("demoblend_take_range_s")
    if isinstance(value, str):
        value = json.loads(value)
    return [float(v) for v in value]


def rig_frames(obj, actions, take):
    """Play each recorded Action on `obj` in Blender and read the pose back per frame:
    a `RigFrames` over all of them, each frame timed on the take's clock (its start is the
    replay's first sample; the Action's ``demoblend_take_range_s`` and ``demoblend_fps``)."""
    import bpy

    roles = _bone_map(obj)
    if "neck" not in roles:
        roles["neck"] = roles["head"]
    finger_roles = [role for role in (f"{f}_{k:02d}.{s}" for s in SIDES for f in FINGERS for k in (1, 2, 3))
                    if role in roles]
    wanted = list(_MEASURED_ROLES) + finger_roles
    scene = bpy.context.scene
    if obj.animation_data is None:
        obj.animation_data_create()
    t_all, heads, rotations, lowest = [], {r: [] for r in wanted}, {r: [] for r in wanted}, []
    pose_bones = list(obj.pose.bones)
    for action in actions:
        start_s = _take_range(action)[0]
        fps = float(action.get("demoblend_fps", scene.render.fps))
        obj.animation_data.action = action
        if hasattr(obj.animation_data, "action_slot") and action.slots:
            obj.animation_data.action_slot = action.slots[0]
        first, last = int(action.frame_range[0]), int(action.frame_range[1])
        for frame in range(first, last + 1):
            scene.frame_set(frame)
            for r in wanted:
                m = np.array(obj.pose.bones[roles[r]].matrix)
                heads[r].append(m[:3, 3])
                rotations[r].append(m[:3, :3])
            lowest.append(min(min(pb.head[2], pb.tail[2]) for pb in pose_bones))
            host = take.first_host_ns + (start_s + (frame - 1) / fps) * 1e9
            t_all.append(float(take.host_to_performance(host)))
    return RigFrames(np.array(t_all), {r: np.array(v) for r, v in heads.items()},
                     {r: np.array(v) for r, v in rotations.items()}, np.array(lowest))


def miscalibrate(factor=None, *, force=None):
    """A calibration edit for `capture_onto`: every eq. 1 scale factor times `factor`, or set
    to `force` (1.0: eq. 1 disabled)."""
    def edit(data):
        data = dict(data)
        data["scale_factors"] = {k: (float(force) if force is not None else float(v) * factor)
                                 for k, v in data["scale_factors"].items()}
        return data
    return edit


def capture_onto(obj, take, *, calibration_edit=None):
    """Process `take` onto `obj` through the public operators, as a pipeline script does:
    ``demoblend.stream(take=..., record=True, calibration="TAKE")``; with `calibration_edit`
    (e.g. `miscalibrate`), ``demoblend.calibrate(take=...)`` first, the stored calibration
    edited, then ``stream(..., calibration="STORED")``. Returns the new Actions in take order."""
    import bpy

    bpy.context.view_layer.objects.active = obj
    bpy.context.scene.demoblend.armature = obj
    before = set(bpy.data.actions.keys())
    if calibration_edit is None:
        result = bpy.ops.demoblend.stream(take=str(take.path), record=True, calibration="TAKE")
    else:
        if bpy.ops.demoblend.calibrate(take=str(take.path)) != {"FINISHED"}:
            raise RuntimeError(f"calibrating '{obj.name}' from {take.path.name} failed")
        store = obj.data.demoblend_calibration
        store.data = json.dumps(calibration_edit(json.loads(store.data)), sort_keys=True)
        result = bpy.ops.demoblend.stream(take=str(take.path), record=True, calibration="STORED")
    if result != {"FINISHED"}:
        raise RuntimeError(f"streaming {take.path.name} onto '{obj.name}' returned {result}")
    actions = [bpy.data.actions[n] for n in set(bpy.data.actions.keys()) - before]
    return sorted(actions, key=lambda a: _take_range(a)[0])


def _recorded_frames(obj, take, calibration_edit=None):
    actions = capture_onto(obj, take, calibration_edit=calibration_edit)
    if len(actions) != len(take.performance.demonstrations):
        raise AssertionError(f"{len(actions)} Actions recorded from {len(take.performance.demonstrations)} "
                             f"demonstrations of {take.path.name}")
    return rig_frames(obj, actions, take)


def measure(obj, take, *, calibration_edit=None):
    """Capture `take` onto `obj` and compare it with the source: `compare`'s dict."""
    return compare(take, rig_geometry(obj), _recorded_frames(obj, take, calibration_edit))


def measure_vest(obj, take):
    """Capture a vest take onto a T-posed `obj`: {segment role: orientation errors (deg)}."""
    roles = _bone_map(obj)
    rest = {role: np.array(obj.data.bones[roles[role]].matrix_local)[:3, :3] for role in VEST_SEGMENTS}
    return compare_segments(take, rest, _recorded_frames(obj, take))


SMALLER_BODY_SCALE = 0.85   # a body of about 1.5 m: the sample humanoid scaled, or Rigify's metarig


def add_rig(kind="sample", scale=1.0):
    """Add a rig as a user would and detect its bone map: 'sample' (the sample humanoid) or
    'rigify' (Rigify's human metarig: its own proportions and an A-pose rest); with `scale`,
    the object is scaled and the scale applied (a smaller or larger body)."""
    import addon_utils
    import bpy

    if kind == "sample":
        if bpy.ops.demoblend.sample_rig_add() != {"FINISHED"}:
            raise RuntimeError("demoblend.sample_rig_add failed")
    elif kind == "rigify":
        addon_utils.enable("rigify", default_set=True)
        bpy.ops.object.armature_human_metarig_add()
        bpy.context.view_layer.objects.active.name = "metarig"
    else:
        raise ValueError(f"unknown rig kind {kind!r}: 'sample' or 'rigify'")
    obj = bpy.context.view_layer.objects.active
    if scale != 1.0:
        obj.scale = (scale,) * 3
        bpy.ops.object.transform_apply(location=False, rotation=False, scale=True)
    bpy.context.view_layer.objects.active = obj
    bpy.context.scene.demoblend.armature = obj
    if bpy.ops.demoblend.bone_map_detect() != {"FINISHED"}:
        raise RuntimeError(f"no bone map detected on '{obj.name}'")
    return obj


def main(argv=None):
    """Write a take from BVH files: ``python tests/support/independent_performer.py
    [--bvh FILE ...] [--names NAMES.json] [--out take.dbtake] [--seed N] [--droop DEG]``.
    Without --bvh, every PN gesture of tests/data/pn-gestures. ``--names``: a JSON object of
    `JointNames` fields for a skeleton with other joint names."""
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--bvh", nargs="*", help="BVH files (default: the PN gestures)")
    parser.add_argument("--names", help="JSON file of JointNames fields for other joint names")
    parser.add_argument("--out", default="independent.dbtake")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--droop", type=float, default=0.0, help="hold the T-pose with the arms this many degrees low")
    args = parser.parse_args(argv)
    names = JointNames(**json.loads(pathlib.Path(args.names).read_text())) if args.names else PN_NAMES
    excerpts = [whole_file(path) for path in args.bvh] if args.bvh else pn_excerpts()
    take = write_take(args.out, excerpts, seed=args.seed, names=names, tpose_droop_deg=args.droop)
    print(f"{take.path}: {take.performance.duration:.1f} s, {len(take.performance.demonstrations)} demonstrations, "
          f"dropped tracker samples {take.dropped}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
