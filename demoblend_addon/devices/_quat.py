"""Quaternion helpers of the device layer, (w, x, y, z) tuples in plain Python.

The devices package must not import the solver (nor numpy, for one product per sample),
so the few operations its parsers need live here, shared by mdv1 and vmc.
"""

from __future__ import annotations


def quat_multiply(a, b):
    """Hamilton product a * b of (w, x, y, z) quaternions (b applied first)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_rotate(q, v):
    """The vector v rotated by the unit (w, x, y, z) quaternion q."""
    w, x, y, z = q
    vx, vy, vz = v
    # v + 2w (q x v) + 2 q x (q x v)
    cx, cy, cz = y * vz - z * vy, z * vx - x * vz, x * vy - y * vx
    cx2, cy2, cz2 = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    return (vx + 2 * (w * cx + cx2), vy + 2 * (w * cy + cy2), vz + 2 * (w * cz + cz2))
