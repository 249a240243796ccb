"""The spine distribution of the paper's §3 (Monheit & Badler): the rotation between the
placed root and the tracked (or sensed) head spread over the spine joints, so the head
bone's world orientation equals its target exactly.

`SpineChain` (the joints, built once from a bone map) and `distribute_spine` (one pose on
Python floats for the live path, or any leading batch axes vectorised; the same math).
Used by both live mappers (`mapping`, `vest`) after `calibration.map_frame` has placed the
root. Pure numpy.
"""

import math
from dataclasses import dataclass, field

import numpy as np

from . import quat
from .errors import SolverError
from .skeleton import FloatPose, Skeleton



@dataclass(frozen=True, eq=False)
class SpineChain:
    """The joints the head-relative rotation is spread over, and the head.

    spine: joint indices from the bottom up, each an ancestor of the next and of the head
    (the neck may be one of them, by profile). share: how much of the rotation between the
    root and the head the spine takes (1 = all of it, each joint an equal 1/m; below 1 the
    head keeps the rest).
    """

    skeleton: Skeleton
    spine: tuple
    head: int
    share: float = 1.0
    _joints: np.ndarray = field(init=False, repr=False)
    _fast: tuple = field(init=False, repr=False)
    _head_parent: int = field(init=False, repr=False)
    _head_rest: tuple = field(init=False, repr=False)

    def __post_init__(self):
        sk = self.skeleton
        spine = tuple(sk.index(j) for j in self.spine)
        head = sk.index(self.head)
        if not spine:
            raise SolverError("the spine distribution needs at least one spine joint")
        if len(set(spine)) != len(spine) or head in spine:
            raise SolverError("spine joints must be distinct and not include the head")
        head_chain = set(int(j) for j in sk.chain(head))
        previous = None
        for j in spine:
            if j not in head_chain:
                raise SolverError(f"spine joint '{sk.names[j]}' is not above head '{sk.names[head]}'")
            if previous is not None and previous not in set(int(k) for k in sk.chain(j)):
                raise SolverError(f"spine joint '{sk.names[j]}' is not below '{sk.names[previous]}'")
            previous = j
        if not (math.isfinite(self.share) and 0.0 <= self.share <= 1.0):
            raise SolverError(f"spine share must be between 0 and 1, got {self.share}")
        object.__setattr__(self, "spine", spine)
        object.__setattr__(self, "head", head)
        object.__setattr__(self, "share", float(self.share))
        object.__setattr__(self, "_joints", sk.chain(head))
        joints = tuple(int(j) for j in sk.chain(head))
        object.__setattr__(self, "_fast", (
            joints,
            tuple(int(sk.parents[j]) for j in joints),
            tuple(tuple(float(c) for c in sk.rest_rotations[j]) for j in joints),
            frozenset(spine) | {head},
        ))
        object.__setattr__(self, "_head_parent", int(sk.parents[head]))
        object.__setattr__(self, "_head_rest", tuple(float(c) for c in sk.rest_rotations[head]))

    @classmethod
    def from_bone_map(cls, skeleton, bone_map, include_neck=True, share=1.0):
        try:
            spine = list(bone_map["spine"])
            head = bone_map["head"]
        except KeyError as missing:
            raise SolverError(f"the bone map has no bone for role {missing.args[0]}") from None
        if include_neck and bone_map.get("neck"):
            spine.append(bone_map["neck"])
        return cls(skeleton, tuple(spine), head, share)


def distribute_spine(chain, rotations, head_rotation, translations=None):
    """Bend the spine toward the tracked head; return the new local rotations (a copy).

    rotations / translations: the current pose (..., J, 4) / (..., J, 3), root already
    placed (its world rotation is the q_s of DESIGN §7). head_rotation: the head bone's
    target world rotation (..., 4), e.g. `map_frame(...).rotations['head']`.

    With the spine joints unbent, Δ = q_head · W_head⁻¹ is the world rotation still
    missing at the head. Each of the m spine joints gets D = Δ^(share/m), expressed in its
    own (unbent) frame F: q_k = F⁻¹ D F. Every such q_k turns everything above by the same
    world rotation D, so the head ends at D^m · W_head; the head bone then takes what is
    left and its world rotation equals `head_rotation` exactly.
    """
    if not isinstance(chain, SpineChain):
        raise SolverError("distribute_spine needs a SpineChain")
    sk = chain.skeleton
    rotations = np.asarray(rotations, dtype=float)
    if rotations.shape[-2:] != (sk.n_joints, 4):
        raise SolverError(f"pose rotations must have shape (..., {sk.n_joints}, 4), got {rotations.shape}")
    head_rotation = np.asarray(head_rotation, dtype=float)
    if head_rotation.shape[-1:] != (4,):
        raise SolverError(f"head target rotation of '{sk.names[chain.head]}' is not a (w, x, y, z) quaternion")
    if rotations.ndim == 2 and head_rotation.ndim == 1:
        target = head_rotation.tolist()
        if not all(map(math.isfinite, target)):
            raise SolverError(f"head target rotation of '{sk.names[chain.head]}' is not a finite quaternion")
        if sum(c * c for c in target) < 1e-18:
            raise SolverError(f"head target rotation of '{sk.names[chain.head]}' is not a rotation")
        return _distribute_spine_single(chain, rotations, quat.normalize_tuple(target))
    if not np.all(np.isfinite(head_rotation)):
        raise SolverError(f"head target rotation of '{sk.names[chain.head]}' is not a finite quaternion")
    if np.any(np.linalg.norm(head_rotation, axis=-1) < 1e-9):
        raise SolverError(f"head target rotation of '{sk.names[chain.head]}' is not a rotation")
    head_rotation = quat.normalize(head_rotation)
    out = np.array(rotations)
    spine = list(chain.spine)
    out[..., spine, :] = quat.IDENTITY
    out[..., chain.head, :] = quat.IDENTITY
    _, rot0 = sk.fk(out, joints=chain._joints)   # rotations only: locations cannot turn the head
    m = len(spine)
    delta = quat.multiply(head_rotation, quat.conjugate(rot0[..., chain.head, :]))
    step = quat.power(delta, chain.share / m)
    frames = rot0[..., spine, :]                                  # (..., m, 4)
    locals_ = quat.multiply(quat.conjugate(frames), quat.multiply(step[..., None, :], frames))
    out[..., spine, :] = locals_
    parent = int(sk.parents[chain.head])
    parent_rot = quat.multiply(quat.power(delta, chain.share), rot0[..., parent, :])
    head_frame = quat.multiply(parent_rot, sk.rest_rotations[chain.head])
    out[..., chain.head, :] = quat.normalize(quat.multiply(quat.conjugate(head_frame), head_rotation))
    # keep each bone on the hemisphere of the pose it replaces (no sign flips frame to frame)
    touched = spine + [chain.head]
    out[..., touched, :] = quat.hemisphere_align(out[..., touched, :], rotations[..., touched, :])
    return out


def _distribute_spine_single(chain, rotations, head_rotation):
    """distribute_spine for one pose on float tuples: the same math (`distribute_spine_floats`)."""
    pose = FloatPose.from_arrays(chain.skeleton, rotations, joints=chain._fast[0])
    distribute_spine_floats(chain, pose, head_rotation)
    out = np.array(rotations)
    touched = list(chain.spine) + [chain.head]
    out[touched] = [pose.rotations[j] for j in touched]
    return out


def distribute_spine_floats(chain, pose, head_rotation):
    """`distribute_spine` of one `skeleton.FloatPose` in place (the live path); head_rotation:
    a unit (w, x, y, z) tuple."""
    mul, cmul, conj, norm = quat.multiply_tuple, quat.conjugate_multiply_tuple, quat.conjugate_tuple, quat.normalize_tuple
    joints, parents, rest_r, reset = chain._fast
    local = pose.rotations
    world = {}
    for k, j in enumerate(joints):
        q = rest_r[k] if j in reset else mul(rest_r[k], norm(local[j]))
        p = parents[k]
        world[j] = q if p < 0 else mul(world[p], q)
    target = head_rotation
    delta = mul(target, conj(world[chain.head]))
    step = quat.power_tuple(delta, chain.share / len(chain.spine))
    for j in chain.spine:
        frame = world[j]
        _store(local, j, norm(cmul(frame, mul(step, frame))))
    parent_rot = mul(quat.power_tuple(delta, chain.share), world[chain._head_parent])
    head_frame = mul(parent_rot, chain._head_rest)
    # each bone on the hemisphere of the pose it replaces (no sign flips frame to frame)
    _store(local, chain.head, norm(cmul(head_frame, target)))
    pose.moved(chain.spine[0])


def _store(local, joint, q):
    """local[joint] = q, on the hemisphere of what it replaces."""
    old = local[joint]
    if q[0] * old[0] + q[1] * old[1] + q[2] * old[2] + q[3] * old[3] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    local[joint] = q
