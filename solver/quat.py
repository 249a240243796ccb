"""Vectorised quaternion math, (w, x, y, z) order as Blender, on arrays of shape (..., 4).

Every function broadcasts over leading dimensions and never loops in Python, so the same
code serves one pose, a batch of poses inside an optimizer step, and whole clips. The
`*_tuple` functions at the end do the same math on one quaternion as plain float tuples,
for per-frame paths where numpy's call overhead would dominate.
"""

import math

import numpy as np

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def normalize(q):
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def conjugate(q):
    q = np.asarray(q, dtype=float)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


inverse = conjugate  # for unit quaternions, which is all this package stores


def multiply(a, b):
    """Hamilton product a * b (apply b first, then a), broadcasting."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ),
        axis=-1,
    )


def rotate(q, v):
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    # v + w t + u x t with t = 2 u x v, written per component: np.cross costs more than
    # the arithmetic on the small arrays FK handles, and gives the same floats
    w, x, y, z = q[..., 0:1], q[..., 1:2], q[..., 2:3], q[..., 3:4]
    vx, vy, vz = v[..., 0:1], v[..., 1:2], v[..., 2:3]
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return np.concatenate((vx + w * tx + (y * tz - z * ty),
                           vy + w * ty + (z * tx - x * tz),
                           vz + w * tz + (x * ty - y * tx)), axis=-1)


def to_matrix(q):
    """Unit quaternions (..., 4) to rotation matrices (..., 3, 3)."""
    q = normalize(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = np.stack(
        (
            1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
        ),
        axis=-1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def from_matrix(m):
    """Rotation matrices (..., 3, 3) to unit quaternions (..., 4) with w >= 0.

    Uses the largest-diagonal branch per element so it stays accurate near 180 degrees.
    """
    m = np.asarray(m, dtype=float)
    shape = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    trace = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    diag = np.stack((trace, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]), axis=-1)
    branch = np.argmax(diag, axis=-1)
    q = np.empty((m.shape[0], 4))
    for b in range(4):
        sel = branch == b
        if not np.any(sel):
            continue
        s = m[sel]
        if b == 0:
            r = np.sqrt(1.0 + trace[sel]) * 2.0
            q[sel] = np.stack(
                (0.25 * r, (s[:, 2, 1] - s[:, 1, 2]) / r, (s[:, 0, 2] - s[:, 2, 0]) / r,
                 (s[:, 1, 0] - s[:, 0, 1]) / r), axis=-1)
        elif b == 1:
            r = np.sqrt(1.0 + s[:, 0, 0] - s[:, 1, 1] - s[:, 2, 2]) * 2.0
            q[sel] = np.stack(
                ((s[:, 2, 1] - s[:, 1, 2]) / r, 0.25 * r, (s[:, 0, 1] + s[:, 1, 0]) / r,
                 (s[:, 0, 2] + s[:, 2, 0]) / r), axis=-1)
        elif b == 2:
            r = np.sqrt(1.0 + s[:, 1, 1] - s[:, 0, 0] - s[:, 2, 2]) * 2.0
            q[sel] = np.stack(
                ((s[:, 0, 2] - s[:, 2, 0]) / r, (s[:, 0, 1] + s[:, 1, 0]) / r, 0.25 * r,
                 (s[:, 1, 2] + s[:, 2, 1]) / r), axis=-1)
        else:
            r = np.sqrt(1.0 + s[:, 2, 2] - s[:, 0, 0] - s[:, 1, 1]) * 2.0
            q[sel] = np.stack(
                ((s[:, 1, 0] - s[:, 0, 1]) / r, (s[:, 0, 2] + s[:, 2, 0]) / r,
                 (s[:, 1, 2] + s[:, 2, 1]) / r, 0.25 * r), axis=-1)
    q = normalize(q)
    q = np.where(q[:, :1] < 0.0, -q, q)
    return q.reshape(shape + (4,))


def from_axis_angle(axis, angle):
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle, dtype=float)[..., None]
    return np.concatenate((np.cos(half), np.sin(half) * axis), axis=-1)


def to_axis_angle(q):
    """Unit quaternions to (axis (..., 3), angle (...)) with angle in [0, pi]."""
    q = normalize(q)
    q = np.where(q[..., :1] < 0.0, -q, q)
    s = np.linalg.norm(q[..., 1:], axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    safe = np.where(s > 1e-12, s, 1.0)[..., None]
    axis = np.where(s[..., None] > 1e-12, q[..., 1:] / safe, np.array([1.0, 0.0, 0.0]))
    return axis, angle


def angle_between(a, b):
    """Rotation angle (radians, in [0, pi]) between unit quaternions, sign-invariant."""
    d = np.abs(np.sum(np.asarray(a) * np.asarray(b), axis=-1))
    return 2.0 * np.arccos(np.clip(d, -1.0, 1.0))


def between_vectors(a, b):
    """The shortest-arc unit quaternion rotating direction a onto direction b."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    d = np.sum(a * b, axis=-1)
    c = np.cross(a, b)
    q = np.concatenate((1.0 + d[..., None], c), axis=-1)
    # Opposite vectors: any axis perpendicular to a works; pick one robustly.
    opposite = d < -1.0 + 1e-12
    if np.any(opposite):
        helper = np.where(np.abs(a[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
        perp = np.cross(a, helper)
        perp = perp / np.linalg.norm(perp, axis=-1, keepdims=True)
        q = np.where(opposite[..., None], np.concatenate((np.zeros_like(d)[..., None], perp), axis=-1), q)
    return normalize(q)


def slerp(a, b, t):
    """Spherical interpolation from a (t=0) to b (t=1) along the shorter arc."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    t = np.asarray(t, dtype=float)[..., None]
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0.0, -b, b)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-9
    safe = np.where(near, 1.0, sin_theta)
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(near, t, np.sin(t * theta) / safe)
    return normalize(wa * a + wb * b)


def power(q, t):
    """q**t: the rotation about q's axis by t times its angle (slerp from identity)."""
    axis, angle = to_axis_angle(q)
    return from_axis_angle(axis, angle * np.asarray(t, dtype=float))


def hemisphere_align(q, reference):
    """Flip each quaternion to the hemisphere of its reference (dot >= 0)."""
    q = np.asarray(q, dtype=float)
    d = np.sum(q * np.asarray(reference, dtype=float), axis=-1, keepdims=True)
    return np.where(d < 0.0, -q, q)


def make_continuous(q, axis=0):
    """Sign-flip a quaternion track along `axis` so consecutive samples stay on one hemisphere."""
    q = np.moveaxis(np.array(q, dtype=float), axis, 0)
    if q.shape[0] > 1:
        dots = np.sum(q[1:] * q[:-1], axis=-1)
        flips = np.cumprod(np.where(dots < 0.0, -1.0, 1.0), axis=0)
        q[1:] *= flips[..., None]
    return np.moveaxis(q, 0, axis)


# -- one quaternion at a time, on tuples of floats ---------------------------------------
#
# Per-frame paths (the live mapping) handle a handful of quaternions per call, where
# numpy's per-call overhead costs ten times the arithmetic. These take and return plain
# tuples and do exactly the math of their array versions above.


def multiply_tuple(a, b):
    """Hamilton product a * b of two (w, x, y, z) tuples."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def conjugate_multiply_tuple(a, b):
    """conjugate(a) * b of two (w, x, y, z) tuples, in one step (the same values)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw + ax * bx + ay * by + az * bz,
            aw * bx - ax * bw - ay * bz + az * by,
            aw * by + ax * bz - ay * bw - az * bx,
            aw * bz - ax * by + ay * bx - az * bw)


def conjugate_tuple(q):
    return (q[0], -q[1], -q[2], -q[3])


def normalize_tuple(q):
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def rotate_tuple(q, v):
    """Rotate the 3-tuple v by the unit quaternion q."""
    w, x, y, z = q
    vx, vy, vz = v
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (vx + w * tx + (y * tz - z * ty),
            vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx))


def transform_point_tuple(position, q, v):
    """position + rotate_tuple(q, v), in one step (the same values): the point v of a frame
    at `position` turned by q."""
    w, x, y, z = q
    vx, vy, vz = v
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (position[0] + (vx + w * tx + (y * tz - z * ty)), position[1] + (vy + w * ty + (z * tx - x * tz)),
            position[2] + (vz + w * tz + (x * ty - y * tx)))


def power_tuple(q, t):
    """q**t for one unit quaternion: the same axis, t times the angle (angle in [0, pi])."""
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    s = math.sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if s <= 1e-12:
        return (1.0, 0.0, 0.0, 0.0)
    half = math.atan2(s, q[0]) * t
    k = math.sin(half) / s
    return (math.cos(half), q[1] * k, q[2] * k, q[3] * k)


def twist_tuple(q, axis):
    """The twist of q about a unit `axis` (swing-twist split), on float tuples.

    E.g. the heading of a tracker: its turn about the up axis. Identity when q has no
    component about `axis` (a half turn perpendicular to it).
    """
    along = q[1] * axis[0] + q[2] * axis[1] + q[3] * axis[2]
    n = math.sqrt(q[0] * q[0] + along * along)
    if n <= 1e-9:
        return (1.0, 0.0, 0.0, 0.0)
    return (q[0] / n, along * axis[0] / n, along * axis[1] / n, along * axis[2] / n)
