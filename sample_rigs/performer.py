"""A reproducible synthetic performer and the demonstration takes it records.

The performer is a body of other proportions than the sample rig (1.84 m, a shorter torso,
longer arms: `bone_table()`), so a T-pose calibration matters. Its ground-truth motion is
made with the solver: minimum-jerk hand paths, arm IK with a natural swivel, the spine
leaning and the head turning toward each target. It wears the paper's four trackers
(spine, head, hand.L, hand.R; each strapped on with a fixed mounting rotation and off its
joint, with optical noise), a 5DT glove on the right hand and holds a WiiMote in the left;
`write_takes` records pointing, pouring and reaching takes through the device layer's own
encoders and parsers and `TakeWriter`, plus a short IMU-vest variant:

========================  ================================================================
``pointing.dbtake``       T-pose, 12 pointings at far targets (index extended at the stroke)
``pouring.dbtake``        T-pose, 12 pours: the hand over a target on a table, a wrist roll
``reaching.dbtake``       T-pose, 12 reaches over the front volume (the hand closes on it)
``pointing_vest.dbtake``  T-pose, 4 pointings, 5-IMU MDV1 vest + a head position tracker
========================  ================================================================

Sources and rates: ``vrpn:Vicon`` POSE on ``spine``, ``head``, ``hand.L``, ``hand.R`` at
120 Hz (one camera frame: the four share a timestamp); ``glove`` SCALARS on ``glove.R``
(thumb..pinky, 0 open .. 1 fist) at 60 Hz; ``wiimote`` ACCEL (g) on ``accel`` at 100 Hz and
BUTTONS (state, pressed, released) on ``buttons`` at every change. The vest take has
``vest`` ORIENTATION on ``spine``, ``head``, ``upper_arm.R``, ``forearm.R``, ``hand.R``
at 100 Hz (MDV1 bundles through `Mdv1Parser`) and ``vrpn:Hat`` POSE on ``head`` at 100 Hz.

Button layout: Home marks the calibration (the performer has held the T-pose for a second
by then); each demonstration is bracketed by an 'A' press (record start) and another 'A'
press (stop), with 'B' pressed at the stroke (the end of a pointing, the peak of the pour,
the moment of the reach), about when a person would press it (a few ms of jitter).

Ground truth: the header's ``metadata`` holds the seed and generator version, the
performer, ``tracker_point_offsets`` (the marker set-up sheet: from each hand tracker to
the wrist, in the tracker's frame; give it to `TrackerMapper`), the calibration window and,
per demonstration, the target (capture space), the true stroke time and every button
time (``t_host_ns`` as in the samples). Everything else (noise-free hand positions, joint
angles) is regenerated deterministically from the seed by `perform`. Clocks are synthetic
(`T0_NS` + device time + a seeded transport latency), so the same seed writes
byte-identical files.

    python sample_rigs/performer.py [--out sample_rigs/takes] [--seed 0]

Reading a take back and measuring a mapping against this ground truth is the tests' job:
`tests/support/take_analysis.py` (``reconstruction_report(take_path, skeleton, bone_map)``).
"""

import argparse
import hashlib
import json
import math
import pathlib
import sys
import zlib
from dataclasses import dataclass, field

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]

# A tool of the repository (this CLI, the tests, the benchmarks), not of the installed
# extension: it imports the bpy-free packages from the repository root.
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
from demoblend_addon import humanoid  # noqa: E402
from demoblend_addon.devices import (  # noqa: E402
    glove as _glove, mdv1 as _mdv1, takefile as _takefile, wiimote as _wiimote,
)
from demoblend_addon.devices.sample import Kind, Sample  # noqa: E402
from solver import quat  # noqa: E402
from solver.ik import ArmChain, solve_arm_batch  # noqa: E402
from solver.skeleton import skeleton_from_bone_table  # noqa: E402

GENERATOR = "demoblend.sample_rigs.performer"
GENERATOR_VERSION = 1
TAKE_NAMES = ("pointing", "pouring", "reaching", "pointing_vest")
DEMOS_PER_TAKE = 12
VEST_DEMOS = 4

# Frozen clocks: the host's monotonic clock when a take starts, and the header's wall clock.
T0_NS = 5_000_000_000_000
CREATED_UTC = "2026-12-12T10:00:00.000000Z"

TRACKER_HZ = 120
OPTICAL_DEVICE_T0 = 1834.25    # the camera system's own clock (s) when a take starts
GLOVE_HZ = 60
WIIMOTE_HZ = 100
VEST_HZ = 100
VEST_DEVICE_T0_US = 7_300_000

HEIGHT = 1.84
# Per-bone length scales relative to the sample humanoid (1.75 m): a shorter torso, longer
# arms, longer legs. A child's offset from its parent's head scales with the parent.
SEGMENT_SCALES = {
    "hips": 0.95, "spine_01": 0.95, "spine_02": 0.95, "spine_03": 0.95, "neck": 1.0, "head": 1.08,
    "clavicle": 1.05, "upper_arm": 1.12, "forearm": 1.12, "hand": 1.12, "thumb": 1.12, "index": 1.12,
    "middle": 1.12, "ring": 1.12, "pinky": 1.12, "thigh": 1.10, "shin": 1.10, "foot": 1.05, "toe": 1.05,
}
HIPS_HEIGHT = 0.95 * 1.10
BONE_MAP = humanoid.BONE_MAP   # same bone names as the sample rig

# Where the performer stands in the capture space: off the origin, turned 25 degrees left.
STANCE_POSITION = np.array([0.45, 0.9, 0.0])
STANCE_YAW = math.radians(25.0)

# The trackers: the bone each rides, where it sits (armature-space offset at rest from the
# bone's head, performer metres) and how it is strapped on (tracker rotation = bone
# rotation · mounting). Hands: a marker cluster on the back of the hand; head: glasses;
# spine: a belt on the lower back.
TRACKER_BONES = {"spine": "hips", "head": "head", "hand.L": "hand.L", "hand.R": "hand.R"}
TRACKER_OFFSETS_REST = {
    "spine": (0.0, 0.11, 0.08),
    "head": (0.0, -0.09, 0.10),
    "hand.L": (0.02, 0.005, 0.03),
    "hand.R": (-0.02, 0.005, 0.03),
}
TRACKER_MOUNTINGS = {
    "spine": ((0.3, -1.0, 0.2), 2.1),
    "head": ((1.0, 0.4, 0.0), -0.9),
    "hand.L": ((0.0, 1.0, 1.0), 1.3),
    "hand.R": ((1.0, 0.0, -0.5), 0.4),
}
# Optical noise (per axis, white): ~0.7 mm and ~0.2 degrees RMS.
POSITION_NOISE_M = 0.0004
ROTATION_NOISE_RAD = math.radians(0.12)
IMU_NOISE_RAD = math.radians(0.2)

# The vest: sensor ids as the default MDV1 body-part table assigns them, the IMU world's
# heading relative to the capture space, and the hat's offset above the head's top.
VEST_SENSORS = {0: "spine", 1: "head", 3: "upper_arm.R", 5: "forearm.R", 7: "hand.R"}
VEST_IMU_WORLD_YAW = math.radians(47.0)
HAT_OFFSET_REST = (0.0, 0.0, 0.015)

# 5DT raw readings (0..255) of this performer's open hand and fist, per finger.
GLOVE_OPEN_RAW = (52, 61, 48, 57, 66)
GLOVE_FIST_RAW = (188, 214, 221, 205, 197)
# The WiiMote's EEPROM accelerometer calibration.
WIIMOTE_ZERO = (517, 522, 509)
WIIMOTE_ONE_G = (622, 626, 615)


# ---------------------------------------------------------------------------------------
# The body
# ---------------------------------------------------------------------------------------


def _scale_of(name):
    base = name.split(".")[0]
    if base not in SEGMENT_SCALES:
        base = base.rsplit("_", 1)[0]      # a phalanx: index_02 -> index
    return SEGMENT_SCALES[base]


def bone_table():
    """(names, parents, heads, tails, rolls) of the performer, from the humanoid's table."""
    names, parents, heads, tails, rolls = humanoid.bone_table()
    new_heads, new_tails = [], []
    for i, name in enumerate(names):
        k = _scale_of(name)
        head, tail = np.array(heads[i], float), np.array(tails[i], float)
        p = parents[i]
        if p < 0:
            new_head = np.array([head[0], head[1], HIPS_HEIGHT])
        else:
            new_head = new_heads[p] + _scale_of(names[p]) * (head - np.array(heads[p], float))
        new_heads.append(new_head)
        new_tails.append(new_head + k * (tail - head))
    return (names, parents, [tuple(h) for h in new_heads], [tuple(t) for t in new_tails], list(rolls))


_SKELETON = None


def skeleton():
    """The performer's solver Skeleton (cached)."""
    global _SKELETON
    if _SKELETON is None:
        _SKELETON = skeleton_from_bone_table(*bone_table())
    return _SKELETON


def _mounting(part):
    axis, angle = TRACKER_MOUNTINGS[part]
    return quat.from_axis_angle(np.array(axis, float), angle)


def _offset_local(sk, part):
    """A tracker's offset from its bone's head, in the bone's own frame."""
    j = sk.index(TRACKER_BONES[part])
    rest = sk.rest_matrices[j]
    return rest[:3, :3].T @ np.array(TRACKER_OFFSETS_REST[part], float)


def tracker_point_offsets():
    """The set-up sheet: {hand part: offset from the tracker to the wrist, tracker frame}."""
    sk = skeleton()
    out = {}
    for part in ("hand.L", "hand.R"):
        out[part] = tuple(float(c) for c in -quat.rotate(quat.conjugate(_mounting(part)), _offset_local(sk, part)))
    return out


# ---------------------------------------------------------------------------------------
# Small motion helpers
# ---------------------------------------------------------------------------------------


def minimum_jerk(s):
    """The minimum-jerk profile 10s³ - 15s⁴ + 6s⁵ on s clamped to [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def _ramp(t, start, end):
    return minimum_jerk((np.asarray(t, float) - start) / max(end - start, 1e-9))


def _yaw(angle):
    return quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), angle)


def _frame_rotation(direction, normal, rest_direction, rest_normal):
    """The world rotation taking a rest (direction, normal) pair onto a new one."""
    def frame(d, n):
        d = np.asarray(d, float) / np.linalg.norm(d)
        n = np.asarray(n, float) - d * float(np.dot(n, d))
        n = n / np.linalg.norm(n)
        return np.stack((d, n, np.cross(d, n)), axis=-1)
    return quat.from_matrix(frame(direction, normal) @ frame(rest_direction, rest_normal).T)


def _hand_rotation(sk, side, finger_direction, palm_normal):
    """The hand bone's world rotation with its fingers along `finger_direction` and its palm
    facing `palm_normal` (rest: the T-pose, fingers out sideways, palms down)."""
    j = sk.index(f"hand.{side}")
    rest = sk.rest_matrices[j]
    rest_q = quat.from_matrix(rest[:3, :3])
    turn = _frame_rotation(finger_direction, palm_normal, rest[:3, 1], (0.0, 0.0, -1.0))
    return quat.normalize(quat.multiply(turn, rest_q))


def _small_rotations(rng, n, sigma):
    """n random rotations with an axis-angle vector of N(0, sigma) per axis."""
    v = rng.normal(0.0, sigma, size=(n, 3))
    angle = np.linalg.norm(v, axis=-1)
    axis = np.where(angle[:, None] > 1e-15, v / np.where(angle > 1e-15, angle, 1.0)[:, None], [1.0, 0.0, 0.0])
    return quat.from_axis_angle(axis, angle)


# ---------------------------------------------------------------------------------------
# The plan of a take
# ---------------------------------------------------------------------------------------


@dataclass
class Demonstration:
    """One demonstration, times in seconds from the take's start, body-frame geometry."""

    index: int
    gesture: str                  # pointing, pouring or reaching
    target: np.ndarray            # body frame (performer's feet at the origin, facing -Y)
    wrist: np.ndarray             # the right wrist at the stroke, body frame
    finger_direction: np.ndarray
    palm_normal: np.ndarray
    lean: float                   # forward spine lean (rad) at full activation
    turn: float                   # spine heading toward the target (rad)
    head_yaw: float
    head_pitch: float
    swivel: float                 # extra elbow swivel (rad) for this demonstration
    roll: float                   # the pour's wrist roll (rad), 0 otherwise
    t_record_start: float
    t_motion_start: float
    t_arrive: float
    t_stroke: float
    t_leave: float
    t_motion_end: float
    t_record_stop: float
    t_stroke_button: float
    curls: tuple                  # glove curls at the stroke


@dataclass
class Plan:
    """A whole take's plan: the T-pose and the demonstrations, seeded."""

    name: str
    gesture: str
    seed: int
    duration: float
    t_tpose_end: float
    t_ready: float
    t_calibrate: float
    demonstrations: list = field(default_factory=list)


READY_RIGHT = np.array([-0.06, -0.12, -0.50])     # wrist from the right shoulder, arm relaxed
HOLD_LEFT = np.array([0.03, -0.30, -0.30])        # wrist from the left shoulder, holding the WiiMote
HOLD_FINGERS_L = (-0.15, -1.0, -0.1)              # the left hand's fingers and palm then
HOLD_PALM_L = (-1.0, 0.0, 0.2)
RELAXED_CURLS = (0.25, 0.22, 0.28, 0.32, 0.38)
TPOSE_CURLS = (0.08, 0.06, 0.07, 0.09, 0.1)
POINTING_CURLS = (0.55, 0.03, 0.9, 0.93, 0.88)
POUR_CURLS = (0.5, 0.58, 0.64, 0.7, 0.74)
REACH_OPEN_CURLS = (0.12, 0.08, 0.08, 0.1, 0.12)
GRASP_CURLS = (0.55, 0.6, 0.64, 0.66, 0.7)

GESTURE_OF_TAKE = {"pointing": "pointing", "pouring": "pouring", "reaching": "reaching", "pointing_vest": "pointing"}


def _rest_positions():
    sk = skeleton()
    pos, _ = sk.fk(sk.rest_pose())
    return pos


def _arm_reach(side):
    sk = skeleton()
    chain = ArmChain.from_bone_map(sk, BONE_MAP, side)
    return chain.upper_length + chain.lower_length


def _spine_pose(lean, turn):
    """Local rotations of hips and spine for a lean/turn (the hips take a share of the turn)."""
    sk = skeleton()
    pose = sk.rest_pose()
    _, rest_rot = sk.fk(pose)
    hips = sk.index("hips")
    pose[hips] = quat.multiply(quat.conjugate(rest_rot[hips]), quat.multiply(_yaw(0.2 * turn), rest_rot[hips]))
    d = quat.multiply(_yaw(0.8 * turn / 3.0), quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), lean / 3.0))
    for name in ("spine_01", "spine_02", "spine_03"):
        j = sk.index(name)
        pose[j] = quat.multiply(quat.conjugate(rest_rot[j]), quat.multiply(d, rest_rot[j]))
    return pose


def _shoulder_at(lean, turn, side="R"):
    sk = skeleton()
    pos, _ = sk.fk(_spine_pose(lean, turn))
    return pos[sk.index(f"upper_arm.{side}")]


def _aim_angles(target, origin):
    d = np.asarray(target, float) - np.asarray(origin, float)
    yaw = math.atan2(d[0], -d[1])          # toward +X (the performer's left) is positive
    pitch = math.atan2(d[2], math.hypot(d[0], d[1]))
    return yaw, pitch


def _plan(name, seed):
    """The seeded plan of take `name`."""
    gesture = GESTURE_OF_TAKE[name]
    rng = np.random.default_rng([seed, TAKE_NAMES.index(name), GENERATOR_VERSION])
    count = VEST_DEMOS if name == "pointing_vest" else DEMOS_PER_TAKE
    reach = _arm_reach("R")
    rest = _rest_positions()
    sk = skeleton()
    head_pos = rest[sk.index("head")]
    plan = Plan(name, gesture, seed, 0.0, t_tpose_end=1.5, t_ready=2.0, t_calibrate=1.3)
    # targets spread over a jittered grid (4 across x 3 up), visited in a shuffled order
    cells = [(i, j) for i in range(4) for j in range(3)]
    order = rng.permutation(len(cells))
    t = plan.t_ready
    for k in range(count):
        ci, cj = cells[order[k % len(cells)]]
        u = (ci + rng.uniform(0.15, 0.85)) / 4.0
        v = (cj + rng.uniform(0.15, 0.85)) / 3.0
        if gesture == "pointing":
            azimuth = math.radians(-70.0 + 110.0 * u)           # negative: to the performer's right
            elevation = math.radians(-25.0 + 55.0 * v)
            distance = rng.uniform(1.6, 3.2)
            direction = np.array([math.sin(azimuth) * math.cos(elevation), -math.cos(azimuth) * math.cos(elevation),
                                  math.sin(elevation)])
            target = _shoulder_at(0.0, 0.0) + distance * direction
        elif gesture == "pouring":
            target = np.array([-0.42 + 0.45 * u, -0.28 - 0.22 * v, rng.uniform(0.92, 1.15)])
        else:
            azimuth = math.radians(-60.0 + 85.0 * u)
            elevation = math.radians(-35.0 + 65.0 * v)
            direction = np.array([math.sin(azimuth) * math.cos(elevation), -math.cos(azimuth) * math.cos(elevation),
                                  math.sin(elevation)])
            extent = rng.uniform(0.66, 0.84) * reach
            target = _shoulder_at(0.0, 0.0) + (extent + 0.08) * direction
        yaw, pitch = _aim_angles(target, head_pos)
        horizontal = math.hypot(target[0], target[1])
        lean = {"pointing": 0.04, "pouring": 0.12, "reaching": 0.08}[gesture] + 0.06 * max(0.0, -math.sin(pitch))
        if gesture != "pointing":
            lean += 0.1 * max(0.0, horizontal - 0.35)
        turn = 0.3 * yaw
        shoulder = _shoulder_at(lean, turn)
        medial = quat.rotate(_yaw(turn), np.array([1.0, 0.0, 0.0]))
        if gesture == "pointing":
            # pointing with the arm nearly straight, as people do (eq. 1 may scale a straight
            # arm just past the rig's reach: the paper's "closest possible solution")
            wrist = shoulder + rng.uniform(0.84, 0.9) * reach * (target - shoulder) / np.linalg.norm(target - shoulder)
            finger = target - wrist
            palm = np.array([0.0, 0.0, -1.0]) + 0.6 * medial
            roll = 0.0
            curls = POINTING_CURLS
        elif gesture == "pouring":
            heading = np.array([target[0] - shoulder[0], target[1] - shoulder[1], 0.0])
            heading /= np.linalg.norm(heading)
            finger = heading + np.array([0.0, 0.0, -0.35])
            finger /= np.linalg.norm(finger)
            wrist = target + np.array([0.0, 0.0, 0.14]) - 0.07 * finger
            palm = medial.copy()
            roll = -math.radians(rng.uniform(85.0, 115.0))
            curls = POUR_CURLS
        else:
            # the wrist where planned from the leaning shoulder, the target in the palm
            finger = direction
            wrist = shoulder + extent * direction
            target = wrist + 0.08 * finger
            palm = medial - np.array([0.0, 0.0, 0.3])
            roll = 0.0
            curls = GRASP_CURLS
        d = float(np.linalg.norm(wrist - shoulder))
        if d > 0.88 * reach:
            # a table a little too far for this arm: the performer steps it closer
            moved = shoulder + 0.88 * reach * (wrist - shoulder) / d
            target = target + (moved - wrist)
            wrist = moved
        if not 0.2 < float(np.linalg.norm(wrist - shoulder)) < 0.97 * reach:
            raise AssertionError(f"{gesture} {k}: the planned wrist is out of the performer's reach")
        # short pauses keep the shipped takes small; every timing varies
        pause = rng.uniform(0.1, 0.2)
        t_record_start = t + pause
        t_motion_start = t_record_start + rng.uniform(0.06, 0.12)
        t_arrive = t_motion_start + rng.uniform(0.6, 0.9)
        if gesture == "pouring":
            t_stroke = t_arrive + rng.uniform(0.28, 0.35)
            t_leave = t_stroke + 0.08 + rng.uniform(0.22, 0.3)
        else:
            t_stroke = t_arrive
            t_leave = t_arrive + rng.uniform(0.1, 0.2)
        t_motion_end = t_leave + rng.uniform(0.5, 0.7)
        t_record_stop = t_motion_end + rng.uniform(0.06, 0.12)
        t_button = t_stroke + float(np.clip(rng.normal(0.0, 0.012), -0.025, 0.025))
        plan.demonstrations.append(Demonstration(
            k, gesture, target, wrist, finger / np.linalg.norm(finger), palm, lean, turn, 0.75 * yaw, 0.6 * pitch,
            math.radians(rng.uniform(0.0, 20.0)), roll, t_record_start, t_motion_start, t_arrive, t_stroke,
            t_leave, t_motion_end, t_record_stop, t_button, curls))
        t = t_record_stop + 0.08
    plan.duration = t + 0.2
    return plan


# ---------------------------------------------------------------------------------------
# Ground-truth motion
# ---------------------------------------------------------------------------------------


@dataclass
class Motion:
    """The performer's noise-free motion at times `t` (s): local pose, FK, per-frame state."""

    t: np.ndarray
    rotations: np.ndarray     # (F, J, 4) local
    translations: np.ndarray  # (F, J, 3) local
    positions: np.ndarray     # (F, J, 3) body frame
    world: np.ndarray         # (F, J, 4) body frame
    curls: np.ndarray         # (F, 5) right glove
    swivel: dict


def _activation(plan, t):
    """Per frame: which demonstration is active (-1 none) and its body activation 0..1."""
    active = np.full(t.shape, -1, dtype=np.int64)
    level = np.zeros(t.shape)
    for d in plan.demonstrations:
        inside = (t >= d.t_motion_start) & (t <= d.t_motion_end)
        active[inside] = d.index
        up = _ramp(t, d.t_motion_start, d.t_arrive)
        down = 1.0 - _ramp(t, d.t_leave, d.t_motion_end)
        level = np.where(inside, np.minimum(up, down), level)
    return active, level


def perform(plan, t):
    """The performer's ground-truth motion of `plan` at the times `t` (seconds)."""
    sk = skeleton()
    t = np.asarray(t, dtype=float)
    n = len(t)
    rest_pos, rest_rot = sk.fk(sk.rest_pose())
    active, level = _activation(plan, t)
    demos = plan.demonstrations
    pick = lambda attr: np.array([0.0] + [getattr(d, attr) for d in demos])[active + 1]
    lean, turn = pick("lean") * level, pick("turn") * level
    head_yaw, head_pitch = pick("head_yaw") * level, pick("head_pitch") * level

    rotations = np.tile(sk.rest_pose(), (n, 1, 1))
    translations = np.zeros((n, sk.n_joints, 3))
    # standing still is never still: a slow sway of the hips, a little breathing in the spine
    hips = sk.index("hips")
    sway = np.stack((0.004 * np.sin(2 * math.pi * 0.17 * t + 0.3), 0.003 * np.sin(2 * math.pi * 0.23 * t + 1.1),
                     0.0015 * np.sin(2 * math.pi * 0.31 * t)), axis=-1)
    translations[:, hips] = quat.rotate(quat.conjugate(rest_rot[hips]), sway)
    rotations[:, hips] = quat.multiply(quat.conjugate(rest_rot[hips]),
                                       quat.multiply(_yaw(0.2 * turn + 0.01 * np.sin(2 * math.pi * 0.13 * t)),
                                                     rest_rot[hips]))
    breathe = 0.008 * np.sin(2 * math.pi * 0.25 * t)
    d = quat.multiply(_yaw(0.8 * turn / 3.0), quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), (lean + breathe) / 3.0))
    for name in ("spine_01", "spine_02", "spine_03"):
        j = sk.index(name)
        rotations[:, j] = quat.multiply(quat.conjugate(rest_rot[j]), quat.multiply(d, rest_rot[j]))
    # the head turns toward the target (world yaw, then pitch about the turned lateral axis)
    chain = sk.chain(sk.index("head"))
    _, rot = sk.fk(rotations, translations, joints=chain)
    head, neck = sk.index("head"), sk.index("neck")
    nod = 0.015 * np.sin(2 * math.pi * 0.41 * t + 0.7)
    look = quat.multiply(_yaw(head_yaw + 0.01 * np.sin(2 * math.pi * 0.19 * t)),
                         quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), -head_pitch + nod))
    # the neck takes a third of the head's turn beyond the spine's, the head the rest
    spine_top = quat.multiply(rot[:, sk.parents[neck]], sk.rest_rotations[neck])
    want_head = quat.multiply(look, rest_rot[head])
    beyond = quat.multiply(want_head, quat.conjugate(quat.multiply(spine_top, sk.rest_rotations[head])))
    neck_world = quat.multiply(quat.power(beyond, 1.0 / 3.0), spine_top)
    rotations[:, neck] = quat.multiply(quat.conjugate(spine_top), neck_world)
    rotations[:, head] = quat.multiply(quat.conjugate(quat.multiply(neck_world, sk.rest_rotations[head])), want_head)

    # arm targets, from where the shoulders now are
    pos0, _ = sk.fk(rotations, translations)
    shoulders = {s: pos0[:, sk.index(f"upper_arm.{s}")] for s in "LR"}
    rest_hand = {s: rest_rot[sk.index(f"hand.{s}")] for s in "LR"}
    tpose_wrist = {s: rest_pos[sk.index(f"hand.{s}")] for s in "LR"}
    shoulder_rest = {s: rest_pos[sk.index(f"upper_arm.{s}")] for s in "LR"}
    to_ready = _ramp(t, plan.t_tpose_end, plan.t_ready)[:, None]
    body_turn = _yaw(0.2 * turn)
    ready_wrist_R = shoulders["R"] + quat.rotate(body_turn, READY_RIGHT)
    hold_wrist_L = shoulders["L"] + quat.rotate(body_turn, HOLD_LEFT)
    tremor = 0.0008 * np.stack([np.sin(2 * math.pi * f * t + p) for f, p in ((3.1, 0.2), (2.3, 1.4), (2.7, 2.0))],
                               axis=-1)
    ready_hand_R = _hand_rotation(sk, "R", (0.0, -0.25, -1.0), (1.0, 0.0, 0.0))
    hold_hand_L = _hand_rotation(sk, "L", HOLD_FINGERS_L, HOLD_PALM_L)
    # T-pose wrists ride the body's sway
    tp_R = tpose_wrist["R"] + (shoulders["R"] - shoulder_rest["R"])
    tp_L = tpose_wrist["L"] + (shoulders["L"] - shoulder_rest["L"])
    wrist_R = tp_R + to_ready * (ready_wrist_R - tp_R)
    wrist_L = tp_L + to_ready * (hold_wrist_L - tp_L) + to_ready * tremor
    every = lambda q: np.broadcast_to(q, (n, 4))
    hand_R = quat.slerp(every(rest_hand["R"]), every(ready_hand_R), to_ready[:, 0])
    hand_L = quat.slerp(every(rest_hand["L"]), every(hold_hand_L), to_ready[:, 0])
    # a held controller is never quite still
    wobble = quat.from_axis_angle(np.array([0.3, 1.0, 0.2]), 0.03)
    hand_L = quat.multiply(hand_L, quat.slerp(every(quat.IDENTITY), every(wobble),
                                              0.5 + 0.5 * np.sin(2 * math.pi * 0.7 * t)))
    swivel_R = np.full(n, math.radians(15.0))
    for dm in demos:
        inside = (t >= dm.t_motion_start) & (t <= dm.t_motion_end)
        if not np.any(inside):
            continue
        ti = t[inside]
        s_out = _ramp(ti, dm.t_motion_start, dm.t_arrive)
        s_back = _ramp(ti, dm.t_leave, dm.t_motion_end)
        s = np.where(ti < dm.t_leave, s_out, 1.0 - s_back)
        start = ready_wrist_R[inside]
        # a curved path: out and up in the middle, as hands move
        arc = np.array([-0.02, 0.0, 0.04])
        path = start + s[:, None] * (dm.wrist - start) + np.sin(math.pi * s)[:, None] * arc
        wrist_R[inside] = path
        stroke_hand = _hand_rotation(sk, "R", dm.finger_direction, dm.palm_normal)
        q = quat.slerp(np.broadcast_to(ready_hand_R, (len(ti), 4)), np.broadcast_to(stroke_hand, (len(ti), 4)), s)
        if dm.roll:
            r = np.minimum(_ramp(ti, dm.t_arrive, dm.t_stroke), 1.0 - _ramp(ti, dm.t_stroke + 0.08, dm.t_leave))
            q = quat.multiply(quat.from_axis_angle(dm.finger_direction, dm.roll * r), q)
        hand_R[inside] = q
        swivel_R[inside] += dm.swivel * s
    for side, wrist, hand, swivel in (("R", wrist_R, hand_R, swivel_R), ("L", wrist_L, hand_L, None)):
        chain = ArmChain.from_bone_map(sk, BONE_MAP, side)
        solution = solve_arm_batch(chain, rotations, wrist, hand, translations, swivel=swivel)
        # The IK rolls a straight arm's upper arm to its "elbow low" hinge; a T-pose is the
        # rest pose (what a vest calibration takes it for): blend from rest into the IK.
        identity = np.broadcast_to(quat.IDENTITY, solution.rotations.shape)
        weight = np.broadcast_to(to_ready[:, :, None], solution.rotations.shape[:2] + (1,))[..., 0]
        rotations[:, list(chain.bones)] = quat.slerp(identity, solution.rotations, weight)
    positions, world = sk.fk(rotations, translations)
    return Motion(t, rotations, translations, positions, world, perform_curls(plan, t), {"R": swivel_R})


# ---------------------------------------------------------------------------------------
# Devices
# ---------------------------------------------------------------------------------------


def _to_capture(positions, rotations, stance_yaw=STANCE_YAW, stance_position=STANCE_POSITION):
    q = _yaw(stance_yaw)
    out_p = None if positions is None else quat.rotate(q, positions) + stance_position
    out_q = None if rotations is None else quat.multiply(q, rotations)
    return out_p, out_q


def tracker_samples_clean(motion, stance_yaw=STANCE_YAW, stance_position=STANCE_POSITION):
    """Noise-free tracker readings {part: (positions (F, 3), rotations (F, 4))}, capture space."""
    sk = skeleton()
    out = {}
    for part, bone in TRACKER_BONES.items():
        j = sk.index(bone)
        p = motion.positions[:, j] + quat.rotate(motion.world[:, j], _offset_local(sk, part))
        q = quat.multiply(motion.world[:, j], _mounting(part))
        out[part] = _to_capture(p, q, stance_yaw, stance_position)
    return out


def _frame_times(duration, hz):
    """Integer-ns device times of a `hz` stream over `duration` s (exact rational steps)."""
    count = int(duration * hz)
    k = np.arange(count, dtype=np.int64)
    return (k * 1_000_000_000) // hz


def _latency(rng, n, base_ns, jitter_ns):
    return base_ns + rng.integers(0, jitter_ns, size=n)


def _round(values, decimals):
    return np.round(np.asarray(values, dtype=float), decimals)


def _optical_samples(motion, times_ns, rng, source, parts, stance_yaw=STANCE_YAW,
                     stance_position=STANCE_POSITION, t_device0=None):
    """Noisy optical POSE samples for `parts`, all of one camera frame sharing its stamps."""
    clean = tracker_samples_clean(motion, stance_yaw, stance_position)
    n = len(times_ns)
    host = T0_NS + times_ns + _latency(rng, n, 2_000_000, 600_000)
    # VRPN stamps are sec + usec of the camera system's clock
    t_device = np.round((OPTICAL_DEVICE_T0 if t_device0 is None else t_device0) + times_ns / 1e9, 6)
    samples = []
    columns = {}
    for part in parts:
        p, q = clean[part]
        p = p + rng.normal(0.0, POSITION_NOISE_M, size=p.shape)
        q = quat.multiply(_small_rotations(rng, n, ROTATION_NOISE_RAD), q)
        q = quat.hemisphere_align(q, np.array([1.0, 0.0, 0.0, 0.0]))
        # a camera system reports ~0.01 mm / 1e-6 steps; rounding also keeps files identical
        # across numpy builds whose last bits differ
        columns[part] = np.concatenate((_round(p, 5), _round(q, 6)), axis=1).tolist()
    hosts, devices = host.tolist(), t_device.tolist()
    for i in range(n):
        for part in parts:
            samples.append(Sample(source, part, hosts[i], devices[i], None, Kind.POSE, tuple(columns[part][i])))
    return samples


def _glove_samples(motion_curls, times_ns, rng):
    """5DT records (raw bytes, noise, quantised) parsed by `FiveDtParser` with this
    performer's open/fist calibration: SCALARS 0..1 on glove.R."""
    calibration = _glove.FingerCalibration([v / 255.0 for v in GLOVE_OPEN_RAW], [v / 255.0 for v in GLOVE_FIST_RAW])
    parser = _glove.FiveDtParser("glove", "glove.R", calibration=calibration)
    open_raw, fist_raw = np.array(GLOVE_OPEN_RAW, float), np.array(GLOVE_FIST_RAW, float)
    raw = open_raw + motion_curls * (fist_raw - open_raw) + rng.normal(0.0, 0.8, size=motion_curls.shape)
    raw = np.clip(np.rint(raw), 0, 255).astype(int).tolist()
    host = (T0_NS + times_ns + _latency(rng, len(times_ns), 5_200_000, 500_000)).tolist()
    samples = []
    for values, stamp in zip(raw, host):
        samples += parser.feed(_glove.encode_record(values), stamp)
    return samples


def _button_timeline(plan):
    """[(t_press, t_release, button)] of the whole take."""
    presses = [(plan.t_calibrate, plan.t_calibrate + 0.15, "home")]
    for d in plan.demonstrations:
        presses.append((d.t_record_start - 0.02, d.t_record_start + 0.08, "a"))
        presses.append((d.t_stroke_button, d.t_stroke_button + 0.08, "b"))
        presses.append((d.t_record_stop - 0.02, d.t_record_stop + 0.08, "a"))
    return presses


def _wiimote_samples(plan, motion_l, times_ns, rng):
    """0x31 reports (buttons + accelerometer) at 100 Hz parsed by `WiimoteParser`: BUTTONS
    at every change and ACCEL (g, calibrated from the EEPROM block) every report."""
    sk = skeleton()
    parser = _wiimote.WiimoteParser("wiimote")
    parser.calibration = _wiimote.parse_calibration(_wiimote.encode_calibration(WIIMOTE_ZERO, WIIMOTE_ONE_G))
    t = times_ns / 1e9
    state = np.zeros(len(t), dtype=np.int64)
    for t_press, t_release, button in _button_timeline(plan):
        state[(t >= t_press) & (t < t_release)] |= _wiimote.button_bits(button)
    # the controller in the left hand: +Y (toward the IR camera) along the fingers, +Z out
    # of the button face (up, under the thumb)
    hand = sk.index("hand.L")
    held = _hand_rotation(sk, "L", HOLD_FINGERS_L, HOLD_PALM_L)
    grip = quat.multiply(quat.conjugate(held), _frame_rotation(HOLD_FINGERS_L, (0.0, 0.0, 1.0),
                                                               (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)))
    controller = quat.multiply(motion_l.world[:, hand], grip)
    # what an accelerometer feels: the reaction to gravity (+1 g up at rest) plus the motion
    p = motion_l.positions[:, hand]
    dt = 1.0 / WIIMOTE_HZ
    accel = np.zeros_like(p)
    accel[1:-1] = (p[2:] - 2 * p[1:-1] + p[:-2]) / (dt * dt)
    felt = (accel + np.array([0.0, 0.0, 9.81])) / 9.81
    local = quat.rotate(quat.conjugate(controller), felt)
    zero, one = np.array(WIIMOTE_ZERO, float), np.array(WIIMOTE_ONE_G, float)
    raw = np.clip(np.rint(zero + local * (one - zero) + rng.normal(0.0, 0.7, size=local.shape)), 0, 1023)
    raw = raw.astype(int).tolist()
    host = (T0_NS + times_ns + _latency(rng, len(t), 4_000_000, 3_000_000)).tolist()
    samples = []
    for stamp, bits, values in zip(host, state.tolist(), raw):
        _, out = parser.parse(_wiimote.encode_accel_report(bits, values), stamp)
        samples += out
    return samples


def _vest_samples(motion, times_ns, rng):
    """MDV1 IMU bundles (5 sensors, Q14) parsed by `Mdv1Parser`: ORIENTATION per sensor."""
    sk = skeleton()
    parser = _mdv1.Mdv1Parser("vest")
    imu_world = _yaw(VEST_IMU_WORLD_YAW)           # IMU world -> capture space
    mountings = _vest_mountings()
    quats = {}
    for sensor_id, part in VEST_SENSORS.items():
        bone = "hips" if part == "spine" else part
        seg = motion.world[:, sk.index(bone)]
        q = quat.multiply(quat.multiply(quat.conjugate(imu_world), seg), quat.conjugate(mountings[part]))
        q = quat.multiply(_small_rotations(rng, len(times_ns), IMU_NOISE_RAD), q)
        quats[sensor_id] = quat.hemisphere_align(q, np.array([1.0, 0.0, 0.0, 0.0])).tolist()
    host = (T0_NS + times_ns + _latency(rng, len(times_ns), 3_100_000, 400_000)).tolist()
    device_us = (times_ns // 1000 + VEST_DEVICE_T0_US).tolist()
    samples = []
    for i, stamp in enumerate(host):
        readings = tuple(_mdv1.SensorReading(sid, tuple(quats[sid][i]), 3) for sid in VEST_SENSORS)
        bundle = _mdv1.ImuBundle(i & 0xFFFF, device_us[i], readings)
        samples += parser.feed(_mdv1.encode(bundle), stamp)
    return samples


def _vest_mountings():
    """How each vest sensor sits on its segment (sensor = segment · mounting⁻¹ in the world);
    the spine sensor is worn flat on the back with its +X pointing forward (the MDV1
    heading reset's convention), at a tilt about that axis."""
    sk = skeleton()
    out = {
        "head": quat.from_axis_angle(np.array([0.2, 1.0, -0.4]), 1.9),
        "upper_arm.R": quat.from_axis_angle(np.array([1.0, -0.3, 0.5]), -2.4),
        "forearm.R": quat.from_axis_angle(np.array([0.1, 0.9, 0.9]), 0.7),
        "hand.R": quat.from_axis_angle(np.array([-0.6, 0.2, 1.0]), 2.8),
    }
    _, rest_rot = sk.fk(sk.rest_pose())
    sensor_world = quat.multiply(_frame_rotation((0.0, -1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
                                 quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.6))
    out["spine"] = quat.multiply(quat.conjugate(sensor_world), rest_rot[sk.index("hips")])
    return out


def _hat_samples(motion, times_ns, rng):
    """A head position tracker (a hat) for the vest take: POSE on vrpn:Hat / head."""
    sk = skeleton()
    head = sk.index("head")
    _, _, heads, tails, _ = bone_table()
    length = float(np.linalg.norm(np.array(tails[head]) - np.array(heads[head])))
    offset = sk.rest_matrices[head][:3, :3].T @ (np.array([0.0, 0.0, length]) + np.array(HAT_OFFSET_REST))
    p = motion.positions[:, head] + quat.rotate(motion.world[:, head], offset)
    q = quat.multiply(motion.world[:, head], quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), 0.4))
    p, q = _to_capture(p, q, 0.0, STANCE_POSITION)
    n = len(times_ns)
    p = p + rng.normal(0.0, POSITION_NOISE_M, size=p.shape)
    q = quat.multiply(_small_rotations(rng, n, ROTATION_NOISE_RAD), q)
    q = quat.hemisphere_align(q, np.array([1.0, 0.0, 0.0, 0.0]))
    rows = np.concatenate((_round(p, 5), _round(q, 6)), axis=1).tolist()
    host = (T0_NS + times_ns + _latency(rng, n, 2_300_000, 600_000)).tolist()
    t_device = np.round(912.5 + times_ns / 1e9, 6).tolist()
    return [Sample("vrpn:Hat", "head", host[i], t_device[i], None, Kind.POSE, tuple(rows[i])) for i in range(n)]


# ---------------------------------------------------------------------------------------
# Writing takes
# ---------------------------------------------------------------------------------------


def _sources(name):
    optical = {"name": "vrpn:Vicon", "type": "vrpn", "settings": {"device": "Vicon@localhost", "up_axis": "z",
                                                                  "sensors": {"0": "spine", "1": "head",
                                                                              "2": "hand.L", "3": "hand.R"}},
               "units": "m", "axes": _takefile.AXES}
    glove_source = {"name": "glove", "type": "5dt", "settings": {"port": "/dev/ttyUSB1", "hand": "right"},
                    "units": "m", "axes": _takefile.AXES}
    wiimote_source = {"name": "wiimote", "type": "wiimote", "settings": {"held": "left hand"},
                      "units": "m", "axes": _takefile.AXES}
    if name == "pointing_vest":
        vest = {"name": "vest", "type": "mdv1", "settings": {"port": "/dev/ttyACM0", "baud": 115200,
                                                             "body_parts": {str(k): v for k, v in
                                                                            VEST_SENSORS.items()}},
                "units": "m", "axes": _takefile.AXES}
        hat = {"name": "vrpn:Hat", "type": "vrpn", "settings": {"device": "Hat@localhost", "up_axis": "z"},
               "units": "m", "axes": _takefile.AXES}
        return [vest, hat, glove_source, wiimote_source]
    return [optical, glove_source, wiimote_source]


def _first_at_or_after(times_ns, t_s):
    k = int(np.searchsorted(times_ns, int(round(t_s * 1e9)), side="left"))
    return min(k, len(times_ns) - 1)


def _metadata(plan, buttons, stance_yaw, stance_position):
    """The header's metadata: performer, set-up sheet, calibration window, ground truth."""
    # the gesture is stored under "kind": the key of the shipped takes' headers (they are
    # byte-for-byte reproducible, so their keys do not change)
    r = lambda v, d=5: [round(float(c), d) for c in v]
    to_capture = lambda p: _to_capture(np.asarray(p, float), None, stance_yaw, stance_position)[0]
    demos = []
    for d, (start, stroke, stop) in zip(plan.demonstrations, buttons["demos"]):
        demos.append({
            "index": d.index, "kind": d.gesture, "target": r(to_capture(d.target)),
            "stroke_wrist": r(to_capture(d.wrist)),
            "t_record_start_ns": start, "t_stroke_button_ns": stroke, "t_record_stop_ns": stop,
            "t_motion_start_ns": T0_NS + int(round(d.t_motion_start * 1e9)),
            "t_stroke_ns": T0_NS + int(round(d.t_stroke * 1e9)),
            "t_motion_end_ns": T0_NS + int(round(d.t_motion_end * 1e9)),
        })
    return {
        "generator": GENERATOR, "generator_version": GENERATOR_VERSION, "seed": plan.seed, "take": plan.name,
        "kind": plan.gesture,
        "performer": {"height_m": HEIGHT, "segment_scales": SEGMENT_SCALES, "handedness": "right",
                      "stance": {"position": r(stance_position), "yaw_deg": round(math.degrees(stance_yaw), 3)}},
        "tracker_point_offsets": {k: r(v, 6) for k, v in tracker_point_offsets().items()},
        "buttons": {"calibrate": "home", "record": "a", "stroke": "b"},
        "calibration": {"t_button_ns": buttons["home"],
                        "tpose_window_ns": [buttons["home"] - 1_000_000_000, buttons["home"]]},
        "noise": {"position_m_per_axis": POSITION_NOISE_M, "rotation_deg_per_axis": math.degrees(ROTATION_NOISE_RAD),
                  "imu_deg_per_axis": math.degrees(IMU_NOISE_RAD)},
        "demonstrations": demos,
    }


def _button_times(samples):
    """t_host_ns of every press of each button in the WiiMote samples."""
    out = {}
    for s in samples:
        if s.channel == "buttons" and s.data[1]:
            for name, bit in _wiimote.BUTTON_BITS.items():
                if int(s.data[1]) & bit:
                    out.setdefault(name, []).append(s.t_host_ns)
    return out


def _freeze_header(path, header):
    """Rewrite a closed take's H record with a frozen header (same layout: preamble, then
    tag + u32 length + JSON body + CRC-32 of tag, length and body)."""
    data = path.read_bytes()
    start = _takefile.PREAMBLE.size
    tag, length = _takefile.RECORD_HEAD.unpack_from(data, start)
    if tag != _takefile.TAG_HEADER:
        raise ValueError(f"{path}: the first record is not a header")
    end = start + _takefile.RECORD_HEAD.size + length + _takefile.CRC.size
    body = json.dumps(header, ensure_ascii=False, allow_nan=False).encode("utf-8")
    head = _takefile.RECORD_HEAD.pack(_takefile.TAG_HEADER, len(body))
    record = head + body + _takefile.CRC.pack(zlib.crc32(body, zlib.crc32(head)))
    path.write_bytes(data[:start] + record + data[end:])


def _write(path, name, samples, metadata):
    samples = sorted(samples, key=lambda s: s.t_host_ns)   # stable: one frame's parts stay in order
    writer = _takefile.TakeWriter(path, _sources(name), metadata, overwrite=True, fsync=False,
                                  flush_interval_s=3600.0)
    try:
        for sample in samples:
            writer.append(sample)
    finally:
        writer.close()
    header = dict(writer.header)
    header["created_utc"] = CREATED_UTC
    header["t_host_ns_at_creation"] = T0_NS
    _freeze_header(pathlib.Path(path), header)


def record_take(name, out_dir, seed=0):
    """Generate and write one take; returns its path."""
    if name not in TAKE_NAMES:
        raise ValueError(f"unknown take {name!r}; the takes are {', '.join(TAKE_NAMES)}")
    plan = _plan(name, seed)
    rng = np.random.default_rng([seed, TAKE_NAMES.index(name), GENERATOR_VERSION, 1])
    vest = name == "pointing_vest"
    stance_yaw = 0.0 if vest else STANCE_YAW
    samples = []
    if vest:
        times = _frame_times(plan.duration, VEST_HZ)
        motion = perform(plan, times / 1e9)
        samples += _vest_samples(motion, times, rng)
        samples += _hat_samples(motion, times + 3_000_000, rng)
    else:
        times = _frame_times(plan.duration, TRACKER_HZ)
        motion = perform(plan, times / 1e9)
        samples += _optical_samples(motion, times, rng, "vrpn:Vicon", tuple(TRACKER_BONES))
    glove_times = _frame_times(plan.duration, GLOVE_HZ) + 4_100_000
    samples += _glove_samples(perform_curls(plan, glove_times / 1e9), glove_times, rng)
    wii_times = _frame_times(plan.duration, WIIMOTE_HZ) + 1_700_000
    wii_samples = _wiimote_samples(plan, perform(plan, wii_times / 1e9), wii_times, rng)
    samples += wii_samples
    presses = _button_times(wii_samples)
    a, b = presses.get("a", []), presses.get("b", [])
    count = len(plan.demonstrations)
    if len(a) != 2 * count or len(b) != count or len(presses.get("home", [])) != 1:
        raise AssertionError(f"take {name}: the button timeline lost a press")
    buttons = {"home": presses["home"][0],
               "demos": [(a[2 * k], b[k], a[2 * k + 1]) for k in range(len(plan.demonstrations))]}
    metadata = _metadata(plan, buttons, stance_yaw, STANCE_POSITION)
    path = pathlib.Path(out_dir) / f"{name}{_takefile.TAKE_SUFFIX}"
    path.parent.mkdir(parents=True, exist_ok=True)
    _write(path, name, samples, metadata)
    return path


def perform_curls(plan, t):
    """The right glove's ground-truth curls (F, 5) at times t: relaxed between
    demonstrations, shaped toward each stroke (pointing: index out, the others curled;
    pouring: holding a bottle; reaching: open on the way, closing on the target)."""
    t = np.asarray(t, float)
    n = len(t)
    to_ready = _ramp(t, plan.t_tpose_end, plan.t_ready)[:, None]
    curls = np.tile(np.array(TPOSE_CURLS), (n, 1))
    curls = curls + to_ready * (np.array(RELAXED_CURLS) - curls)
    for dm in plan.demonstrations:
        inside = (t >= dm.t_motion_start) & (t <= dm.t_motion_end)
        if not np.any(inside):
            continue
        ti = t[inside]
        s_out = _ramp(ti, dm.t_motion_start, dm.t_arrive)
        s_back = _ramp(ti, dm.t_leave, dm.t_motion_end)
        s = np.where(ti < dm.t_leave, s_out, 1.0 - s_back)
        if dm.gesture == "reaching":
            opened = np.array(REACH_OPEN_CURLS)
            grasp = _ramp(ti, dm.t_arrive - 0.05, dm.t_arrive + 0.2) * (1.0 - s_back)
            shape = np.array(RELAXED_CURLS) + s[:, None] * (opened - np.array(RELAXED_CURLS))
            curls[inside] = shape + grasp[:, None] * (np.array(dm.curls) - shape)
        else:
            close = np.where(ti < dm.t_leave, _ramp(ti, dm.t_motion_start + 0.3 * (dm.t_arrive - dm.t_motion_start),
                                                    dm.t_arrive), 1.0 - s_back)
            curls[inside] = np.array(RELAXED_CURLS) + close[:, None] * (np.array(dm.curls) - np.array(RELAXED_CURLS))
    return np.clip(curls, 0.0, 1.0)


def write_takes(out_dir=ROOT / "sample_rigs" / "takes", seed=0):
    """Write every take (`TAKE_NAMES`) into out_dir; returns {name: path}."""
    return {name: record_take(name, out_dir, seed) for name in TAKE_NAMES}


def file_digest(path):
    return hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "sample_rigs" / "takes"), help="folder for the take files")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    paths = write_takes(args.out, args.seed)
    total = 0
    for path in paths.values():
        size = path.stat().st_size
        total += size
        print(f"{path}: {size / 1e6:.2f} MB  sha256 {file_digest(path)[:16]}")
    print(f"total {total / 1e6:.2f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
