"""Spatial constraints on the blended pose at the parameterization frame (paper §5, eq. 2-3).

Each constraint names an effector joint and a few points or directions fixed in that
joint's frame (a fingertip offset, a pointing axis); from their world positions at the
param frame it returns a residual vector, zero exactly when the constraint is met. Its
error metric is the squared residual norm, f_i = |r_i|^2, so that eq. 3,

    e(w) = sum_i c_i n_i f_i(M(w)),

is exactly the squared norm of the stacked residuals sqrt(c_i n_i) r_i: least-squares
optimizers and scalar ones (Nelder-Mead, ...) minimise the identical objective. `c_i` is the
constraint's priority; `n_i` balances units and, unless given, is computed per cluster as
1 / (the variance of the constraint's feature over the cluster's examples), so a typical
spread of the examples counts as 1 for every constraint. Errors are reported per constraint
as |r_i|: metres for positions, chordal angle (2 sin(theta/2), about radians) for directions
and rotations.

World axes: Z is up, as in Blender; the planar constraint works in the XY plane.

Features are what the constraint measures, for selecting the k nearest examples and for
RBF interpolation: example j's features versus the target's, both in the same units.
"""

import numpy as np

from . import quat
from .errors import SolverError

_POINT, _DIRECTION = 1.0, 0.0


def _vec3(value, what):
    v = np.asarray(value, dtype=float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise SolverError(f"{what} must be three finite numbers, got {value!r}")
    return v


def _unit(v, axis=-1):
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0)


class Constraint:
    """Base class: an effector, local vectors it needs, priority `c_i`, normalisation `n_i`."""

    target_size = 3
    residual_size = 3
    feature_size = 3
    kind = "constraint"

    def __init__(self, effector, priority=1.0, normalization=None):
        self.effector = str(effector)
        self.priority = float(priority)
        if not np.isfinite(self.priority) or self.priority <= 0.0:
            raise SolverError(f"{self.kind} constraint on '{effector}': priority must be positive")
        self.normalization = None if normalization is None else float(normalization)
        if self.normalization is not None and not (self.normalization > 0.0):
            raise SolverError(f"{self.kind} constraint on '{effector}': normalization must be positive")

    def local_vectors(self):
        """[(vector in the effector's frame, is_point)]: what residual() receives in world space."""
        raise NotImplementedError

    def bind(self, skeleton):
        """This constraint with anything it takes from the rig filled in (default: itself)."""
        return self

    def target_met_by(self, position, rotation, point_distance=1.0):
        """A target (..., target_size) that an effector at position (..., 3), rotation
        (..., 4) meets exactly (pointing: `point_distance` along its ray)."""
        raise NotImplementedError

    def residual(self, vectors, target):
        """Residual (..., residual_size) from world vectors (..., n, 3) and target (..., target_size)."""
        raise NotImplementedError

    def features(self, vectors):
        raise NotImplementedError

    def target_features(self, target, example_vectors):
        """Target's features (..., feature_size); example_vectors (N, n, 3) of the cluster."""
        raise NotImplementedError

    def spread_features(self, vectors):
        """What the automatic normalisation measures the examples' spread of (default: features)."""
        return self.features(vectors)

    def check_target(self, target):
        target = np.asarray(target, dtype=float)
        if target.shape[-1:] != (self.target_size,):
            raise SolverError(
                f"{self.kind} constraint on '{self.effector}' needs a target of "
                f"{self.target_size} numbers, got shape {target.shape}")
        if not np.isfinite(target).all():
            raise SolverError(
                f"target of the {self.kind} constraint on '{self.effector}' contains NaN or "
                f"infinite values")
        return target

    def world_vectors(self, position, rotation_matrix):
        """World vectors (..., n, 3) from the effector's position (..., 3) and rotation (..., 3, 3)."""
        local = np.array([v for v, _ in self.local_vectors()])
        is_point = np.array([p for _, p in self.local_vectors()])
        world = np.einsum("...ij,nj->...ni", rotation_matrix, local)
        return world + is_point[:, None] * np.asarray(position)[..., None, :]

    def error(self, position, rotation_matrix, target):
        """|r|: the unweighted error of an effector pose against a target."""
        r = self.residual(self.world_vectors(position, rotation_matrix), self.check_target(target))
        return np.linalg.norm(r, axis=-1)


class PositionConstraint(Constraint):
    """3-DOF: a point of the effector (its head, or `offset` in its frame) at the target."""

    kind = "position"

    def __init__(self, effector, offset=(0.0, 0.0, 0.0), priority=1.0, normalization=None):
        super().__init__(effector, priority, normalization)
        self.offset = _vec3(offset, "offset")

    def local_vectors(self):
        return [(self.offset, _POINT)]

    def residual(self, vectors, target):
        return vectors[..., 0, :] - target

    def target_met_by(self, position, rotation, point_distance=1.0):
        return position + quat.rotate(rotation, self.offset)

    def features(self, vectors):
        return vectors[..., 0, :]

    def target_features(self, target, example_vectors):
        return target


class PointingConstraint(Constraint):
    """2-DOF: the ray from `origin` along `axis` (both in the effector's frame) hits the target.

    Residual: world axis minus the unit direction from the ray origin to the target (three
    numbers, two degrees of freedom); its norm is the chordal pointing angle.

    axis=None (default): the effector bone's own direction, taken from the rig when the
    constraint is bound to a skeleton (`InverseBlender` does it) -- `Skeleton.bone_axis`:
    the bone's tip when the rig records one (a BVH End Site, a Blender bone's tail); else on
    rigs whose rest orients the bones (Blender's: a bone lies along its local +Y) local +Y;
    else (BVH rigs: every rest frame parallel to the root's, so +Y means nothing) toward the
    bone's child (the children's mean offset when it has several), or for a leaf without an
    End Site its parent's direction continued. `axis_source` says which was used ("given",
    "tip", "+Y", "child '<name>'", "children", "parent").
    """

    kind = "pointing"
    feature_size = 3

    def __init__(self, effector, axis=None, origin=(0.0, 0.0, 0.0), priority=1.0,
                 normalization=None):
        super().__init__(effector, priority, normalization)
        if axis is None:
            self.axis, self.axis_source = None, None
        else:
            axis = _vec3(axis, "pointing axis")
            if np.linalg.norm(axis) < 1e-9:
                raise SolverError(f"pointing constraint on '{effector}': the axis has zero length")
            self.axis, self.axis_source = axis / np.linalg.norm(axis), "given"
        self.origin = _vec3(origin, "pointing origin")

    def bind(self, skeleton):
        if self.axis is not None:
            return self
        axis, source = skeleton.bone_axis(self.effector)
        bound = PointingConstraint(self.effector, axis, self.origin, self.priority, self.normalization)
        bound.axis_source = source
        return bound

    def local_vectors(self):
        if self.axis is None:
            raise SolverError(
                f"pointing constraint on '{self.effector}' has no axis yet: give axis= or let "
                f"InverseBlender take the bone's direction from the rig")
        return [(self.origin, _POINT), (self.axis, _DIRECTION)]

    def residual(self, vectors, target):
        return vectors[..., 1, :] - _unit(target - vectors[..., 0, :])

    def target_met_by(self, position, rotation, point_distance=1.0):
        return (position + quat.rotate(rotation, self.origin)
                + float(point_distance) * quat.rotate(rotation, self.axis))

    def features(self, vectors):
        return vectors[..., 1, :]

    def target_features(self, target, example_vectors):
        # The ray origins of the examples barely move compared with target distances: their
        # mean is where the cluster points from.
        return _unit(target - example_vectors[:, 0, :].mean(axis=0))


class PlanarConstraint(Constraint):
    """2-DOF: the effector point is over the target in the horizontal (XY) plane.

    The target is a 3D point; its height is ignored (see HeightRangeConstraint).
    """

    kind = "planar"
    residual_size = 2
    feature_size = 2

    def __init__(self, effector, offset=(0.0, 0.0, 0.0), priority=1.0, normalization=None):
        super().__init__(effector, priority, normalization)
        self.offset = _vec3(offset, "offset")

    def local_vectors(self):
        return [(self.offset, _POINT)]

    def residual(self, vectors, target):
        return vectors[..., 0, :2] - target[..., :2]

    def target_met_by(self, position, rotation, point_distance=1.0):
        return position + quat.rotate(rotation, self.offset)

    def features(self, vectors):
        return vectors[..., 0, :2]

    def target_features(self, target, example_vectors):
        return target[..., :2]


class HeightRangeConstraint(Constraint):
    """1-DOF: the effector point's height lies in [target z + low, target z + high].

    Zero error anywhere inside the range (pour from an acceptable height above a container),
    the distance to the range outside it.
    """

    kind = "height range"
    residual_size = 1
    # A range is no point in feature space: every example inside it is as good as any
    # other, so it takes no part in choosing the nearest examples or in RBF (feature_size
    # 0); its normalisation still uses the spread of the examples' heights.
    feature_size = 0

    def __init__(self, effector, low, high, offset=(0.0, 0.0, 0.0), priority=1.0, normalization=None):
        super().__init__(effector, priority, normalization)
        self.low, self.high = float(low), float(high)
        if not (np.isfinite(self.low) and np.isfinite(self.high) and self.low <= self.high):
            raise SolverError(f"height range constraint on '{effector}': need low <= high, got {low}, {high}")
        self.offset = _vec3(offset, "offset")

    def local_vectors(self):
        return [(self.offset, _POINT)]

    def residual(self, vectors, target):
        z = vectors[..., 0, 2]
        base = target[..., 2]
        above = np.maximum(z - (base + self.high), 0.0)
        below = np.minimum(z - (base + self.low), 0.0)
        return (above + below)[..., None]

    def target_met_by(self, position, rotation, point_distance=1.0):
        point = position + quat.rotate(rotation, self.offset)
        return point - np.array([0.0, 0.0, 0.5 * (self.low + self.high)])

    def features(self, vectors):
        return vectors[..., 0, 2:2]

    def target_features(self, target, example_vectors):
        return np.asarray(target)[..., 2:2]

    def spread_features(self, vectors):
        return vectors[..., 0, 2:3]


def _rotation_columns(q):
    """The rotated x, y, z axes of unit quaternions (..., 4), as rows (..., 3, 3)."""
    return np.swapaxes(quat.to_matrix(q), -1, -2)


class RotationConstraint(Constraint):
    """Effector orientation toward a target quaternion (w, x, y, z), world space.

    axis=None: the full orientation (3 DOF); residual = the difference of the three axis
    vectors / sqrt(2), whose norm is the chordal angle 2 sin(theta/2). axis given (a vector in
    the effector's frame, e.g. (1, 0, 0)): only that axis must match the same axis of the
    target orientation (2 DOF; the "x-axis of the tri-axes manipulator" of the paper's Fig. 4c).
    """

    kind = "rotation"
    target_size = 4

    def __init__(self, effector, axis=None, priority=1.0, normalization=None):
        super().__init__(effector, priority, normalization)
        if axis is None:
            self.axis = None
            self.residual_size = self.feature_size = 9
        else:
            a = _vec3(axis, "rotation axis")
            if np.linalg.norm(a) < 1e-9:
                raise SolverError(f"rotation constraint on '{effector}': the axis has zero length")
            self.axis = a / np.linalg.norm(a)
            self.residual_size = self.feature_size = 3

    def local_vectors(self):
        if self.axis is None:
            return [(np.eye(3)[i], _DIRECTION) for i in range(3)]
        return [(self.axis, _DIRECTION)]

    def _target_vectors(self, target):
        q = np.asarray(target, dtype=float)
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
        if self.axis is None:
            return _rotation_columns(q)  # (..., 3, 3): world x, y, z axes
        return quat.rotate(q, self.axis)[..., None, :]

    def target_met_by(self, position, rotation, point_distance=1.0):
        return np.asarray(rotation, dtype=float)

    def check_target(self, target):
        target = super().check_target(target)
        if np.any(np.linalg.norm(target, axis=-1) < 1e-9):
            raise SolverError(f"rotation constraint on '{self.effector}': zero-length target quaternion")
        return target

    def residual(self, vectors, target):
        diff = vectors - self._target_vectors(target)
        if self.axis is None:
            return diff.reshape(diff.shape[:-2] + (9,)) / np.sqrt(2.0)
        return diff[..., 0, :]

    def features(self, vectors):
        if self.axis is None:
            return vectors.reshape(vectors.shape[:-2] + (9,)) / np.sqrt(2.0)
        return vectors[..., 0, :]

    def target_features(self, target, example_vectors):
        tv = self._target_vectors(target)
        if self.axis is None:
            return tv.reshape(tv.shape[:-2] + (9,)) / np.sqrt(2.0)
        return tv[..., 0, :]


class ConstraintSet:
    """Several constraints combined as eq. 3, with the bookkeeping the optimizer needs.

    Targets of all constraints travel as one flat vector (..., target_size) -- the
    constraints' own targets concatenated in order; residuals likewise. With `skeleton`,
    each constraint is bound to it first (`Constraint.bind`: a pointing axis from the rig).
    """

    def __init__(self, constraints, skeleton=None):
        if isinstance(constraints, ConstraintSet):
            constraints = constraints.constraints
        if isinstance(constraints, Constraint):
            constraints = [constraints]
        self.constraints = tuple(constraints)
        if not self.constraints:
            raise SolverError("give at least one constraint to solve for")
        for c in self.constraints:
            if not isinstance(c, Constraint):
                raise SolverError(f"{c!r} is not a solver constraint")
        if skeleton is not None:
            # What a constraint takes from the rig (a pointing axis) is filled in here.
            self.constraints = tuple(c.bind(skeleton) for c in self.constraints)
        self.effectors = []
        vectors, slots = {}, []
        for c in self.constraints:
            if c.effector not in vectors:
                self.effectors.append(c.effector)
                vectors[c.effector] = []
            start = len(vectors[c.effector])
            vectors[c.effector] += c.local_vectors()
            slots.append((c.effector, slice(start, len(vectors[c.effector]))))
        self.local_vectors = {e: np.array([v for v, _ in vectors[e]]) for e in self.effectors}
        self.is_point = {e: np.array([p for _, p in vectors[e]]) for e in self.effectors}
        self._slots = slots
        self.target_slices = self._layout([c.target_size for c in self.constraints])
        self.residual_slices = self._layout([c.residual_size for c in self.constraints])
        self.feature_slices = self._layout([c.feature_size for c in self.constraints])
        self.target_size = self.target_slices[-1].stop
        self.residual_size = self.residual_slices[-1].stop
        self.feature_size = self.feature_slices[-1].stop

    @staticmethod
    def _layout(sizes):
        out, start = [], 0
        for s in sizes:
            out.append(slice(start, start + s))
            start += s
        return out

    def __len__(self):
        return len(self.constraints)

    def pack_targets(self, targets):
        """A flat target array (..., target_size) from one target per constraint, or pass-through."""
        if isinstance(targets, (list, tuple)) and len(self.constraints) > 1 and len(targets) == len(self.constraints):
            parts = [np.asarray(t, dtype=float) for t in targets]
            # One part per constraint only when each has that constraint's target size;
            # otherwise it is a list of flat targets (a batch).
            if all(p.ndim >= 1 and p.shape[-1] == c.target_size for p, c in zip(parts, self.constraints)):
                lead = np.broadcast_shapes(*(p.shape[:-1] for p in parts))
                targets = np.concatenate([np.broadcast_to(p, lead + p.shape[-1:]) for p in parts], axis=-1)
        targets = np.asarray(targets, dtype=float)
        if targets.shape[-1:] != (self.target_size,):
            sizes = ", ".join(f"{c.kind} {c.target_size}" for c in self.constraints)
            raise SolverError(
                f"expected targets of {self.target_size} numbers ({sizes}), got shape {targets.shape}")
        for c, s in zip(self.constraints, self.target_slices):
            c.check_target(targets[..., s])
        return targets

    def _split(self, world):
        for c, (effector, slot) in zip(self.constraints, self._slots):
            yield c, world[effector][..., slot, :]

    def residuals(self, world, targets, scales):
        """Stacked weighted residuals (..., residual_size): sqrt(c_i n_i) r_i.

        world: {effector: world vectors (..., n_e, 3)}; targets (..., target_size) broadcasting.
        """
        if len(self.constraints) == 1:
            c = self.constraints[0]
            effector, slot = self._slots[0]
            return scales[0] * c.residual(world[effector][..., slot, :], targets)
        parts = [
            scale * c.residual(vectors, targets[..., ts])
            for (c, vectors), ts, scale in zip(self._split(world), self.target_slices, scales)
        ]
        return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=-1)

    def errors_from_residuals(self, residuals, scales):
        """Unweighted error |r_i| per constraint (..., n_constraints) from stacked residuals."""
        if len(self.constraints) == 1:
            return np.sqrt((residuals * residuals).sum(axis=-1, keepdims=True)) / scales[0]
        return np.stack([
            np.linalg.norm(residuals[..., s], axis=-1) / scale
            for s, scale in zip(self.residual_slices, scales)], axis=-1)

    def features(self, world):
        return np.concatenate([c.features(v) for c, v in self._split(world)], axis=-1)

    def target_features(self, targets, example_world):
        if len(self.constraints) == 1:
            effector, slot = self._slots[0]
            return self.constraints[0].target_features(targets, example_world[effector][..., slot, :])
        out = []
        for (c, ex), ts in zip(self._split(example_world), self.target_slices):
            out.append(c.target_features(targets[..., ts], ex))
        lead = np.broadcast_shapes(*(o.shape[:-1] for o in out))
        return np.concatenate([np.broadcast_to(o, lead + o.shape[-1:]) for o in out], axis=-1)

    def normalizations(self, example_world):
        """n_i per constraint: given, or 1 / variance of its feature over the examples."""
        out = []
        for c, (effector, slot) in zip(self.constraints, self._slots):
            if c.normalization is not None:
                out.append(c.normalization)
                continue
            f = c.spread_features(example_world[effector][..., slot, :])  # (N, d)
            var = float(np.mean(np.sum((f - f.mean(axis=0)) ** 2, axis=-1)))
            # Identical examples give no scale; then the raw units count (n = 1).
            out.append(1.0 / var if var > 1e-12 else 1.0)
        return np.array(out)
