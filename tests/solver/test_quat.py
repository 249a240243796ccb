"""Quaternion math (w, x, y, z) against scipy's Rotation (which stores x, y, z, w)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from solver import quat


def _to_scipy(q):
    q = np.asarray(q, dtype=float)
    return Rotation.from_quat(np.concatenate((q[..., 1:], q[..., :1]), axis=-1))


def _from_scipy(r):
    xyzw = r.as_quat()
    return np.concatenate((xyzw[..., 3:], xyzw[..., :3]), axis=-1)


def _same_rotation(a, b, atol=1e-12):
    """Equal as rotations: q and -q are the same rotation."""
    d = np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1))
    return np.allclose(d, 1.0, atol=atol)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def _random_quats(rng, n):
    return quat.normalize(rng.normal(size=(n, 4)))


def test_multiply_matches_scipy_composition(rng):
    a, b = _random_quats(rng, 200), _random_quats(rng, 200)
    ours = quat.multiply(a, b)
    theirs = _from_scipy(_to_scipy(a) * _to_scipy(b))   # scipy: a * b applies b first
    assert _same_rotation(ours, theirs)


def test_rotate_and_to_matrix_match_scipy(rng):
    q = _random_quats(rng, 200)
    v = rng.normal(size=(200, 3))
    assert np.allclose(quat.rotate(q, v), _to_scipy(q).apply(v), atol=1e-12)
    assert np.allclose(quat.to_matrix(q), _to_scipy(q).as_matrix(), atol=1e-12)
    # a non-unit quaternion is normalised by to_matrix
    assert np.allclose(quat.to_matrix(3.0 * q), _to_scipy(q).as_matrix(), atol=1e-12)


def test_from_matrix_round_trips_including_half_turns(rng):
    q = _random_quats(rng, 300)
    axes = rng.normal(size=(40, 3))
    half_turns = quat.from_axis_angle(axes, np.full(40, np.pi) - rng.uniform(0, 1e-7, 40))
    q = np.concatenate((q, half_turns, [quat.IDENTITY], quat.from_axis_angle(np.eye(3), [np.pi] * 3)))
    m = _to_scipy(q).as_matrix()
    back = quat.from_matrix(m)
    assert _same_rotation(back, q, atol=1e-12)
    assert np.all(back[:, 0] >= 0.0)
    assert np.allclose(quat.to_matrix(back), m, atol=1e-12)
    # batch shapes are kept
    assert quat.from_matrix(m.reshape(-1, 2, 3, 3)).shape == (len(m) // 2, 2, 4)


def test_axis_angle_matches_scipy_rotvec(rng):
    axes = rng.normal(size=(200, 3))
    angles = rng.uniform(-3.0, 3.0, 200)
    q = quat.from_axis_angle(axes, angles)
    unit = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
    assert _same_rotation(q, _from_scipy(Rotation.from_rotvec(unit * angles[:, None])))
    axis, angle = quat.to_axis_angle(q)
    assert np.all((angle >= 0.0) & (angle <= np.pi))
    assert np.allclose(axis * angle[:, None], _to_scipy(q).as_rotvec(), atol=1e-10)
    # identity: any axis, zero angle
    axis, angle = quat.to_axis_angle(quat.IDENTITY)
    assert angle == 0.0 and np.isclose(np.linalg.norm(axis), 1.0)


def test_inverse_and_angle_between(rng):
    a, b = _random_quats(rng, 100), _random_quats(rng, 100)
    assert _same_rotation(quat.multiply(a, quat.inverse(a)), np.tile(quat.IDENTITY, (100, 1)))
    assert _same_rotation(quat.conjugate(a), _from_scipy(_to_scipy(a).inv()))
    expected = (_to_scipy(a).inv() * _to_scipy(b)).magnitude()
    assert np.allclose(quat.angle_between(a, b), expected, atol=1e-7)
    assert np.allclose(quat.angle_between(a, -a), 0.0, atol=1e-7)


def test_between_vectors(rng):
    a = rng.normal(size=(200, 3))
    b = rng.normal(size=(200, 3))
    b[:10] = -a[:10] * rng.uniform(0.5, 2.0, (10, 1))       # opposite: any perpendicular axis
    b[10:20] = a[10:20] * 3.0                              # same direction: identity
    a[20:25] = [[0.0, 1.0, 0.0]] * 5
    b[20:25] = [[0.0, -1.0, 0.0]] * 5
    q = quat.between_vectors(a, b)
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)
    assert np.allclose(quat.rotate(q, unit(a)), unit(b), atol=1e-9)
    assert np.allclose(np.linalg.norm(q, axis=-1), 1.0)
    # shortest arc: the angle equals the angle between the vectors
    cos = np.clip(np.sum(unit(a) * unit(b), axis=-1), -1, 1)
    assert np.allclose(quat.to_axis_angle(q)[1], np.arccos(cos), atol=1e-6)


def test_slerp_matches_scipy(rng):
    a, b = _random_quats(rng, 50), _random_quats(rng, 50)
    t = rng.uniform(0.0, 1.0, 50)
    ours = quat.slerp(a, b, t)
    for i in range(50):
        s = Slerp([0.0, 1.0], _to_scipy(np.stack((a[i], b[i]))))
        assert _same_rotation(ours[i], _from_scipy(s([t[i]]))[0], atol=1e-10)
    assert _same_rotation(quat.slerp(a, b, 0.0), a) and _same_rotation(quat.slerp(a, b, 1.0), b)
    # the shorter arc, whatever b's sign; nearly equal inputs stay finite
    assert np.allclose(quat.slerp(a, -b, t), quat.slerp(a, b, t), atol=1e-12)
    assert np.all(np.isfinite(quat.slerp(a, a + 1e-12, 0.5)))


def test_power(rng):
    q = _random_quats(rng, 100)
    half = quat.power(q, 0.5)
    assert _same_rotation(quat.multiply(half, half), q, atol=1e-12)
    third = quat.power(q, 1.0 / 3.0)
    assert _same_rotation(quat.multiply(third, quat.multiply(third, third)), q, atol=1e-12)
    assert _same_rotation(quat.power(q, 0.0), np.tile(quat.IDENTITY, (100, 1)))
    assert _same_rotation(quat.power(-q, 0.5), half)  # sign of the input does not matter
    assert np.allclose(quat.to_axis_angle(quat.power(q, 0.25))[1], 0.25 * quat.to_axis_angle(q)[1], atol=1e-9)


def test_hemisphere_align_and_make_continuous(rng):
    q = _random_quats(rng, 100)
    ref = _random_quats(rng, 100)
    aligned = quat.hemisphere_align(q, ref)
    assert np.all(np.sum(aligned * ref, axis=-1) >= 0.0)
    assert _same_rotation(aligned, q)
    track = quat.from_axis_angle([0.0, 0.0, 1.0], np.linspace(0.0, 12.0, 400))  # several turns
    flipped = track * np.where(rng.uniform(size=(400, 1)) < 0.5, -1.0, 1.0)
    smooth = quat.make_continuous(flipped)
    assert np.all(np.sum(smooth[1:] * smooth[:-1], axis=-1) > 0.0)
    assert _same_rotation(smooth, track)
    # along another axis of a (frames, joints, 4) array
    batch = np.stack((flipped, flipped), axis=0)            # (2, 400, 4)
    assert np.all(np.sum(np.diff(quat.make_continuous(batch, axis=1), axis=1) ** 2, axis=-1) < 0.01)


def test_broadcasting_over_leading_axes(rng):
    a = _random_quats(rng, 12).reshape(3, 4, 4)
    b = _random_quats(rng, 4)
    v = rng.normal(size=(3, 4, 3))
    assert quat.multiply(a, b).shape == (3, 4, 4)
    assert quat.rotate(a, v).shape == (3, 4, 3)
    assert quat.to_matrix(a).shape == (3, 4, 3, 3)
    assert np.allclose(quat.multiply(a, b)[1, 2], quat.multiply(a[1, 2], b[2]))
    assert quat.multiply(quat.IDENTITY, quat.IDENTITY).shape == (4,)


def test_tuple_versions_match_the_array_versions(rng):
    a, b = _random_quats(rng, 50), _random_quats(rng, 50)
    v = rng.normal(size=(50, 3))
    t = rng.uniform(-1.0, 2.0, 50)
    for i in range(50):
        qa, qb = tuple(a[i]), tuple(b[i])
        assert np.allclose(quat.multiply_tuple(qa, qb), quat.multiply(a[i], b[i]), atol=1e-15)
        assert np.allclose(quat.rotate_tuple(qa, tuple(v[i])), quat.rotate(a[i], v[i]), atol=1e-14)
        assert np.allclose(quat.conjugate_tuple(qa), quat.conjugate(a[i]))
        assert np.allclose(quat.normalize_tuple(tuple(3.0 * a[i])), a[i], atol=1e-15)
        assert _same_rotation(quat.power_tuple(qa, t[i]), quat.power(a[i], t[i]), atol=1e-12)
    assert quat.power_tuple((1.0, 0.0, 0.0, 0.0), 0.3) == (1.0, 0.0, 0.0, 0.0)
