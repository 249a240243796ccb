"""The glove's fingers: each hand's phalanges as curl chains, and the curls (0 open .. 1
fist, thumb..pinky, on the `GLOVE_CHANNELS`) turned into their local rotations.

Shared by both live mappers (`mapping.TrackerMapper`, `vest.VestMapper`): the chains are
built once from the rig's rest pose (`hand_finger_chains`), a frame's curls are held per
hand until the next glove sample (`curl_fingers`, on floats for the live path) and a take's
curls are forward-filled and written at once (`curl_fingers_batch`). Pure numpy.
"""

import math
from dataclasses import dataclass

import numpy as np

from .body import FINGERS, GLOVE_CHANNELS, SIDES
from .errors import SolverError
from .mapped_pose import forward_fill

# Largest flexion (rad) of each phalanx at a curl of 1 (a fist): MCP, PIP, DIP for the
# fingers; the thumb's CMC/MCP/IP joints flex less.
FINGER_FLEXION = (math.radians(85.0), math.radians(100.0), math.radians(70.0))
THUMB_FLEXION = (math.radians(35.0), math.radians(50.0), math.radians(65.0))
# How far the thumb's curl leans across the palm (toward the little finger) rather than
# straight toward the palm: it opposes the fingers instead of folding onto the index.
_THUMB_ACROSS = 1.0



@dataclass(frozen=True)
class FingerChains:
    """The phalanges of one hand the glove curls.

    joints: joint indices, five fingers (thumb..pinky) x up to three phalanges, flattened;
    finger: for each joint, which glove value (0 thumb .. 4 pinky) drives it;
    axes: each joint's flexion axis in its own rest frame (a positive rotation curls);
    max_angles: each joint's flexion (rad) at a curl of 1.
    """

    side: str
    joints: tuple
    finger: tuple
    axes: tuple
    max_angles: tuple

    @property
    def index(self):
        """The joints as an index array (cached), for writing a pose's rows at once."""
        cached = self.__dict__.get("_index")
        if cached is None:
            cached = np.array(self.joints, dtype=np.int64)
            object.__setattr__(self, "_index", cached)
        return cached


def finger_chains(skeleton, bone_map, side, flexion=None):
    """One hand's FingerChains (None without finger bones in the bone map).

    Flexion axes from the rig's rest pose, so the curl works whatever the bone rolls.

    The palm's side is found from the hand's own geometry: with `radial` the direction
    across the knuckles toward the index (pinky knuckle -> index knuckle) and `d` a
    finger's direction, the palm faces ``side_sign * d x radial`` (a left and a right hand
    are mirror images). A finger curls toward the palm: about ``d x palm``. The thumb curls
    toward the palm and across it, toward the little finger.
    """
    rest = skeleton.rest_matrices
    phalanges = {}
    for finger in FINGERS:
        names = [bone_map.get(f"{finger}_{k:02d}.{side}") for k in (1, 2, 3)]
        joints = [skeleton.index(n) for n in names if n]
        if joints:
            phalanges[finger] = joints
    if not phalanges:
        return None
    knuckles = {f: rest[j[0], :3, 3] for f, j in phalanges.items()}
    directions = {f: rest[j[0], :3, 1] for f, j in phalanges.items()}   # a bone's Y axis runs head -> tail
    long_fingers = [f for f in FINGERS[1:] if f in phalanges]
    hand_dir = None
    hand = bone_map.get(f"hand.{side}")
    if hand:
        hand_dir = rest[skeleton.index(hand), :3, 1]
    mean_dir = np.mean([directions[f] for f in long_fingers], axis=0) if long_fingers else hand_dir
    if mean_dir is None:
        mean_dir = directions[next(iter(phalanges))]
    mean_dir = mean_dir / np.linalg.norm(mean_dir)
    radial = None
    if len(long_fingers) >= 2:
        radial = knuckles[long_fingers[0]] - knuckles[long_fingers[-1]]
    elif long_fingers and "thumb" in phalanges:
        radial = knuckles["thumb"] - knuckles[long_fingers[0]]
    sign = 1.0 if side == "L" else -1.0
    palm = None
    if radial is not None:
        radial = radial - mean_dir * float(np.dot(radial, mean_dir))
        if np.linalg.norm(radial) > 1e-6:
            radial = radial / np.linalg.norm(radial)
            palm = sign * np.cross(mean_dir, radial)
    if palm is None:
        # no spread of knuckles to read: a T-posed hand is taken palm down
        down = np.array([0.0, 0.0, -1.0])
        palm = down - mean_dir * float(np.dot(down, mean_dir))
        if np.linalg.norm(palm) < 1e-6:
            palm = np.array([0.0, -1.0, 0.0])
        radial = sign * np.cross(palm / np.linalg.norm(palm), mean_dir)
    palm = palm / np.linalg.norm(palm)
    joints, finger_index, axes, angles = [], [], [], []
    for f_index, finger in enumerate(FINGERS):
        if finger not in phalanges:
            continue
        if finger == "thumb":
            toward = palm - _THUMB_ACROSS * radial
            limits = THUMB_FLEXION
        else:
            toward = palm
            limits = FINGER_FLEXION
        if flexion is not None and finger in flexion:
            limits = tuple(float(a) for a in flexion[finger])
        for k, j in enumerate(phalanges[finger]):
            d = rest[j, :3, 1]
            axis = np.cross(d, toward)
            if np.linalg.norm(axis) < 1e-6:
                axis = np.cross(d, palm)
            if np.linalg.norm(axis) < 1e-6:
                raise SolverError(f"cannot find the flexion axis of finger bone '{skeleton.names[j]}'")
            axis = axis / np.linalg.norm(axis)
            local = rest[j, :3, :3].T @ axis
            joints.append(j)
            finger_index.append(f_index)
            axes.append(tuple(float(c) for c in local))
            angles.append(float(limits[min(k, len(limits) - 1)]))
    return FingerChains(side, tuple(joints), tuple(finger_index), tuple(axes), tuple(angles))


def finger_curl_rotations(chains, curls):
    """Local rotations (n, 4) of a hand's phalanges for 5 curls (0 open .. 1 fist), or
    ((F, n, 4) for curls (F, 5)). Values are clamped to 0..1."""
    curls = np.clip(np.asarray(curls, dtype=float), 0.0, 1.0)
    half = 0.5 * curls[..., list(chains.finger)] * np.asarray(chains.max_angles)
    axes = np.asarray(chains.axes)
    return np.concatenate((np.cos(half)[..., None], np.sin(half)[..., None] * axes), axis=-1)


def curl_rows(chains, curls):
    """finger_curl_rotations for one frame on floats (the live path)."""
    rows = []
    for f, axis, limit in zip(chains.finger, chains.axes, chains.max_angles):
        c = curls[f]
        c = 0.0 if c < 0.0 else (1.0 if c > 1.0 else c)
        h = 0.5 * c * limit
        s = math.sin(h)
        rows.append((math.cos(h), s * axis[0], s * axis[1], s * axis[2]))
    return rows


def check_curls(channel, values):
    """A glove sample as 5 floats (thumb..pinky); a bad one raises and is not held."""
    try:
        values = [float(v) for v in values]
    except (TypeError, ValueError):
        raise SolverError(f"glove '{channel}' must give 5 numbers (thumb..pinky)") from None
    if len(values) < 5:
        raise SolverError(f"glove '{channel}' gave {len(values)} values; it needs 5 (thumb..pinky)")
    return values[:5]


def hand_finger_chains(skeleton, bone_map, flexion=None):
    """{side: FingerChains} of the hands whose finger bones the bone map names."""
    chains = {}
    for side in SIDES:
        found = finger_chains(skeleton, bone_map, side, flexion)
        if found is not None:
            chains[side] = found
    return chains


def curl_fingers(pose, chains_by_side, held_curls, fingers=None):
    """One frame: take this frame's glove samples into `held_curls` ({side: 5 floats},
    updated in place) and write every held hand's phalanges into `pose` (J, 4), in place.
    `fingers`: {glove channel: 5 curls} or None."""
    hold_curls(chains_by_side, held_curls, fingers)
    for side, curls in held_curls.items():
        chains = chains_by_side.get(side)
        if chains is not None:
            pose[chains.index] = curl_rows(chains, curls)


def hold_curls(chains_by_side, held_curls, fingers):
    """Take this frame's glove samples ({glove channel: 5 curls} or None) into `held_curls`
    ({side: 5 floats}, in place); a bad sample raises and is not held."""
    if fingers:
        for side in chains_by_side:
            values = fingers.get(GLOVE_CHANNELS[side])
            if values is not None:
                held_curls[side] = check_curls(GLOVE_CHANNELS[side], values)


def curl_fingers_floats(rows, chains_by_side, held_curls, fingers, written):
    """`curl_fingers` on a list of rotation tuples (a `skeleton.FloatPose`'s rotations), in
    place. `written`: {side: (curls, phalanx rotations)} of the curls last turned into
    rotations, updated: a glove slower than the trackers repeats its curls frame after
    frame, and those rotations are reused."""
    hold_curls(chains_by_side, held_curls, fingers)
    for side, curls in held_curls.items():
        chains = chains_by_side.get(side)
        if chains is None:
            continue
        last = written.get(side)
        if last is None or last[0] != curls:
            last = written[side] = (curls, curl_rows(chains, curls))
        for j, q in zip(chains.joints, last[1]):
            rows[j] = q


def curl_fingers_batch(pose, chains_by_side, held_curls, fingers_arrays, n):
    """F frames: forward-fill each glove's (F, 5) curls from `held_curls` (NaN rows are
    missing samples), write the phalanges into `pose` (F, J, 4) in place and return the
    held curls after the last frame (what F calls of `curl_fingers` would leave)."""
    held_after = dict(held_curls)
    for side, chains in chains_by_side.items():
        channel = GLOVE_CHANNELS[side]
        values = None if not fingers_arrays else fingers_arrays.get(channel)
        held = held_after.get(side)
        if values is None:
            if held is None:
                continue
            curls, seen_curls = np.tile(np.asarray(held, float), (n, 1)), np.ones(n, dtype=bool)
        else:
            values = np.asarray(values, dtype=float)
            if values.ndim != 2 or values.shape[0] != n or values.shape[1] < 5:
                raise SolverError(f"glove '{channel}' arrays must be ({n}, 5) curls (thumb..pinky)")
            curls, seen_curls = forward_fill(values[:, :5], None if held is None else np.asarray(held, float),
                                             channel)
        joints = list(chains.joints)
        pose[:, joints] = np.where(seen_curls[:, None, None], finger_curl_rotations(chains, curls),
                                   pose[:, joints])
        if seen_curls[-1]:
            held_after[side] = [float(c) for c in curls[-1]]
    return held_after
