"""Each constraint is zero exactly when it is satisfied; eq. 3 bookkeeping."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import solver
from solver import quat
from solver.constraints import (
    ConstraintSet, HeightRangeConstraint, PlanarConstraint, PointingConstraint, PositionConstraint,
    RotationConstraint,
)

RNG = np.random.default_rng(0)


def random_pose():
    position = RNG.normal(size=3)
    rotation = quat.normalize(RNG.normal(size=4))
    return position, quat.to_matrix(rotation), rotation


def test_position_constraint_with_offset():
    c = PositionConstraint("hand", offset=(0.0, 0.1, 0.0))
    p, m, q = random_pose()
    point = p + quat.rotate(q, [0.0, 0.1, 0.0])
    assert c.error(p, m, point) < 1e-12
    assert np.isclose(c.error(p, m, point + [0.0, 0.0, 0.03]), 0.03)


def test_pointing_constraint_is_zero_only_along_the_ray():
    c = PointingConstraint("index", axis=(0.0, 2.0, 0.0), origin=(0.0, 0.05, 0.0))
    p, m, q = random_pose()
    origin = p + quat.rotate(q, [0.0, 0.05, 0.0])
    axis = quat.rotate(q, [0.0, 1.0, 0.0])
    for distance in (0.3, 2.0, 50.0):
        assert c.error(p, m, origin + distance * axis) < 1e-12
    assert c.error(p, m, origin - 2.0 * axis) > 1.9  # behind the finger is not pointing at it
    side = np.cross(axis, RNG.normal(size=3))
    side /= np.linalg.norm(side)
    angle = 0.01
    target = origin + np.cos(angle) * axis + np.sin(angle) * side
    assert np.isclose(c.error(p, m, target), 2 * np.sin(angle / 2), rtol=1e-9)
    assert c.residual_size == 3


def test_planar_constraint_ignores_height():
    c = PlanarConstraint("hand")
    p, m, _ = random_pose()
    assert c.error(p, m, p + [0.0, 0.0, 5.0]) < 1e-12
    assert np.isclose(c.error(p, m, p + [0.03, -0.04, 0.0]), 0.05)


def test_height_range_is_zero_inside_and_the_distance_outside():
    c = HeightRangeConstraint("hand", 0.1, 0.3)
    p, m, _ = random_pose()
    base = p - [0.0, 0.0, 0.2]  # the hand is 0.2 above the target: inside
    assert c.error(p, m, base) == 0.0
    assert c.error(p, m, p - [0.0, 0.0, 0.1]) == 0.0           # at the low end
    assert np.isclose(c.error(p, m, p - [0.0, 0.0, 0.05]), 0.05)  # too low by 5 cm
    assert np.isclose(c.error(p, m, p - [0.0, 0.0, 0.42]), 0.12)  # too high by 12 cm
    with pytest.raises(solver.SolverError, match="low <= high"):
        HeightRangeConstraint("hand", 0.3, 0.1)


def test_rotation_constraint_full_and_about_one_axis():
    full = RotationConstraint("hand")
    one_axis = RotationConstraint("hand", axis=(1.0, 0.0, 0.0))
    p, m, q = random_pose()
    assert full.error(p, m, q) < 1e-12
    assert full.error(p, m, -q) < 1e-12  # q and -q are one orientation
    twist = quat.multiply(q, quat.from_axis_angle([1.0, 0.0, 0.0], 0.7))
    assert np.isclose(full.error(p, m, twist), 2 * np.sin(0.35), rtol=1e-9)
    # A twist about the constrained axis keeps that axis: no error about one axis.
    assert one_axis.error(p, m, twist) < 1e-12
    tilt = quat.multiply(q, quat.from_axis_angle([0.0, 0.0, 1.0], 0.2))
    assert np.isclose(one_axis.error(p, m, tilt), 2 * np.sin(0.1), rtol=1e-9)


def test_constraint_set_stacks_residuals_with_priorities_and_normalisations():
    cs = ConstraintSet([PositionConstraint("hand"), PlanarConstraint("hand", priority=4.0),
                        PointingConstraint("index", axis=(0.0, 1.0, 0.0))])
    assert cs.target_size == 9 and cs.residual_size == 8
    assert cs.effectors == ["hand", "index"]
    targets = cs.pack_targets([np.zeros(3), np.ones(3), np.full(3, 2.0)])
    assert targets.shape == (9,)
    # A list of flat targets is a batch, not one part per constraint.
    assert cs.pack_targets([np.arange(9.0)] * 3).shape == (3, 9)
    assert cs.pack_targets([np.zeros((4, 3)), np.ones(3), np.ones(3)]).shape == (4, 9)
    world = {"hand": np.array([[[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]]), "index": np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])}
    scales = np.array([1.0, 2.0, 1.0])
    r = cs.residuals(world, targets[None], scales)
    errors = cs.errors_from_residuals(r, scales)
    assert np.allclose(errors[0], [1.0, np.sqrt(2.0), np.linalg.norm([1.0, 0, 0] - np.ones(3) * 2 / np.sqrt(12))])
    # eq. 3: the objective is the squared norm of the weighted stack.
    objective = np.sum(r ** 2)
    assert np.isclose(objective, errors[0, 0] ** 2 + 4.0 * errors[0, 1] ** 2 + errors[0, 2] ** 2)
    with pytest.raises(solver.SolverError, match="NaN"):
        cs.pack_targets([np.zeros(3), [np.nan, 0.0, 0.0], np.zeros(3)])
    with pytest.raises(solver.SolverError, match="9 numbers"):
        cs.pack_targets(np.zeros(4))


def test_automatic_normalisation_is_the_inverse_feature_variance():
    cs = ConstraintSet([PositionConstraint("hand"), PositionConstraint("hand", normalization=3.0)])
    points = RNG.normal(size=(10, 1, 3)) * 0.2
    world = {"hand": np.concatenate((points, points), axis=1)}
    n = cs.normalizations(world)
    variance = np.mean(np.sum((points[:, 0] - points[:, 0].mean(axis=0)) ** 2, axis=-1))
    assert np.isclose(n[0], 1.0 / variance)
    assert n[1] == 3.0

_finite = st.floats(-1.0, 1.0, allow_nan=False)
_vector = st.tuples(_finite, _finite, _finite)
_quaternion = st.tuples(_finite, _finite, _finite, _finite).filter(lambda q: sum(c * c for c in q) > 1e-2)


@settings(max_examples=60, deadline=None)
@given(_vector, _quaternion, _vector, st.floats(0.05, 20.0))
def test_constraints_vanish_exactly_at_targets_built_from_the_pose(position, rotation, offset, distance):
    p = np.array(position)
    q = quat.normalize(np.array(rotation))
    m = quat.to_matrix(q)
    point = p + quat.rotate(q, offset)
    axis = quat.rotate(q, [0.0, 1.0, 0.0])
    checks = [
        (PositionConstraint("e", offset=offset), point),
        (PointingConstraint("e", axis=(0.0, 1.0, 0.0), origin=offset), point + distance * axis),
        (PlanarConstraint("e", offset=offset), point - [0.0, 0.0, distance]),
        (HeightRangeConstraint("e", 0.0, distance, offset=offset), point - [0.0, 0.0, 0.5 * distance]),
        (RotationConstraint("e"), q),
        (RotationConstraint("e", axis=offset if np.linalg.norm(offset) > 1e-3 else (1.0, 0.0, 0.0)), q),
    ]
    for constraint, target in checks:
        assert constraint.error(p, m, target) < 1e-9, constraint.kind
    # ... and do not vanish once the target moves off what the constraint controls.
    assert PositionConstraint("e", offset=offset).error(p, m, point + [0.0, 0.0, 0.01]) > 0.0099
    assert PlanarConstraint("e", offset=offset).error(p, m, point + [0.01, 0.0, 0.0]) > 0.0099
    assert PointingConstraint("e", axis=(0.0, 1.0, 0.0), origin=offset).error(p, m, point - distance * axis) > 1.99
