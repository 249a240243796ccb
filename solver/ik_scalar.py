"""The arm IK's single-pose solver on Python floats: `solve_arm`, the scalar twin of
`ik.solve_arm_batch`.

For one pose (the live path: one frame, two arms) numpy's per-call overhead would cost ten
times the arithmetic, so the same math is written here on tuples of floats; everything
about the method, the conventions and the `ArmChain` it reads is in `ik`'s module
docstring, and the tuning constants are `ik`'s, shared by both. The tests hold the two
equal frame by frame (`tests/solver/test_ik.py`). Pure Python + numpy at the edges.
"""

import math

import numpy as np

from . import quat
from .errors import SolverError
from .skeleton import FloatPose
from .ik import (
    FOREARM_TEST_TO, GOLDEN_STEPS, INV_GOLDEN, ROOT_STEPS, SWIVEL_STEP, UPPER_ARM_TEST_FROM,
    VERTICAL_REFERENCE_BLEND, ArmChain, ArmSolution,
)


def solve_arm(chain, rotations, target_position, target_rotation=None, translations=None,
              swivel=None, avoid_torso=True):
    """Solve one arm for one pose (see the module docstring).

    The same math as `ik.solve_arm_batch` written on Python floats: for one pose, numpy's
    per-call overhead would cost ten times the arithmetic.
    """
    if not isinstance(chain, ArmChain):
        raise SolverError("solve_arm needs an ArmChain (ArmChain.from_skeleton)")
    sk = chain.skeleton
    fast = chain._single
    ancestors = fast["ancestors"]
    n_joints = sk.n_joints
    rotations = np.asarray(rotations, dtype=float)
    if rotations.shape != (n_joints, 4):
        raise SolverError(f"pose rotations must have shape ({n_joints}, 4), got {rotations.shape}")
    try:
        tx, ty, tz = (target_position.tolist() if isinstance(target_position, np.ndarray)
                      else (float(c) for c in target_position))
        tx, ty, tz = float(tx), float(ty), float(tz)
    except (TypeError, ValueError):
        raise SolverError(f"wrist target must be a 3-vector, got {target_position!r}") from None
    if not (math.isfinite(tx) and math.isfinite(ty) and math.isfinite(tz)):
        raise SolverError(f"wrist target of '{sk.names[chain.hand]}' is not finite: {(tx, ty, tz)}")
    if target_rotation is not None:
        try:
            qh = (tuple(target_rotation.tolist()) if isinstance(target_rotation, np.ndarray)
                  else tuple(float(c) for c in target_rotation))
        except (TypeError, ValueError):
            qh = ()
        if len(qh) != 4:
            raise SolverError(f"hand target rotation must be a (w, x, y, z) quaternion, got {target_rotation!r}")
        qn = math.sqrt(qh[0] * qh[0] + qh[1] * qh[1] + qh[2] * qh[2] + qh[3] * qh[3])
        if not (math.isfinite(qn) and qn > 1e-9):
            raise SolverError(f"hand target rotation of '{sk.names[chain.hand]}' is not a valid quaternion: {qh}")
        qh = (qh[0] / qn, qh[1] / qn, qh[2] / qn, qh[3] / qn)
    phi0 = chain.default_swivel if swivel is None else float(swivel)
    if not math.isfinite(phi0):
        raise SolverError("swivel angle must be finite")

    # only the arm's ancestors (spine, clavicle) and its own bones are read
    read = fast["read_joints"]
    rows = [None] * n_joints
    for j, q in zip(read, rotations[fast["read_index"]].tolist()):
        rows[j] = q
    locations = None
    if translations is not None:
        translations = np.asarray(translations, dtype=float)
        if translations.shape != (n_joints, 3):
            raise SolverError(f"pose translations must have shape ({n_joints}, 3), got {translations.shape}")
        locations = dict(zip(read, translations[fast["read_index"]].tolist()))
    for j in ancestors:
        q = rows[j]
        if not math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]) > 1e-12:
            raise SolverError(f"pose rotation of '{sk.names[j]}' is not a valid quaternion")
    if target_rotation is None:
        cur = rows[chain.hand]
        if not math.sqrt(sum(x * x for x in cur)) > 1e-12:
            raise SolverError(f"pose rotation of '{sk.names[chain.hand]}' is not a valid quaternion")
    q_u, q_f, q_h, phi, reached, E, W, err, clearance = solve_arm_floats(
        chain, FloatPose(sk, rows, locations), (tx, ty, tz), None if target_rotation is None else qh, phi0,
        swivel is None, avoid_torso)
    return ArmSolution(np.array((q_u, q_f, q_h)), chain.bones, phi, reached, np.array(E), np.array(W), err,
                       clearance)


def solve_arm_floats(chain, pose, target, qh, phi0, evidence=True, avoid_torso=True):
    """`solve_arm` on a `skeleton.FloatPose` (the live path), inputs checked: the wrist target
    (3-tuple), the hand's unit rotation or None (the hand keeps its local rotation), the
    starting swivel; `evidence`: move it by the reach and the hand (no swivel given).
    Returns (upper arm, forearm, hand local rotations on the hemisphere of the pose's,
    swivel, reached, elbow, wrist, target error, clearance); the pose is not changed."""
    fast = chain._single
    world = pose.world
    tx, ty, tz = target
    Pp, Rp = world(fast["parent"])
    offset_u = fast["rest_t_u"]
    location = pose.locations.get(chain.upper_arm)
    if location is not None:
        offset_u = _add(offset_u, _qrot(fast["rest_r_u"], location))
    S = _qpoint(Pp, Rp, offset_u)
    sx, sy, sz = S
    R_ubase = _qmul(Rp, fast["rest_r_u"])
    cap0 = _qpoint(*world(fast["cap_bottom_joint"]), fast["cap_bottom_offset"])
    cap1 = _qpoint(*world(fast["cap_top_joint"]), fast["cap_top_offset"])
    fwd = _qrot(world(fast["chest"])[1], fast["body_forward"])

    a, b = chain.upper_length, chain.lower_length
    dx, dy, dz = tx - sx, ty - sy, tz - sz
    d_raw = math.sqrt(dx * dx + dy * dy + dz * dz)
    if d_raw > 1e-9:
        nx, ny, nz = dx / d_raw, dy / d_raw, dz / d_raw
    else:
        nx, ny, nz = fwd
    d = min(max(d_raw, fast["lo"]), fast["hi"])
    c = (a * a - b * b + d * d) / (2.0 * d)
    r = math.sqrt(max(a * a - c * c, 0.0))
    C = (sx + nx * c, sy + ny * c, sz + nz * c)
    W = (sx + nx * d, sy + ny * d, sz + nz * d)
    n = (nx, ny, nz)
    down = fast["world_down"]
    blend = VERTICAL_REFERENCE_BLEND * (nx * down[0] + ny * down[1] + nz * down[2])
    g = (down[0] - blend * fwd[0], down[1] - blend * fwd[1], down[2] - blend * fwd[2])
    k = g[0] * nx + g[1] * ny + g[2] * nz
    ux, uy, uz = g[0] - k * nx, g[1] - k * ny, g[2] - k * nz
    ul = math.sqrt(ux * ux + uy * uy + uz * uz)
    if ul <= 1e-9:
        ux, uy, uz = _reject(fwd, n)
        ul = math.sqrt(ux * ux + uy * uy + uz * uz)
        if ul <= 1e-9:
            ux, uy, uz = _cross(n, (down[0] + fwd[0], down[1] + fwd[1], down[2] + fwd[2]))
            ul = math.sqrt(ux * ux + uy * uy + uz * uz)
    ux, uy, uz = ux / ul, uy / ul, uz / ul
    if chain.side != "L":
        vx, vy, vz = -(ny * uz - nz * uy), -(nz * ux - nx * uz), -(nx * uy - ny * ux)
    else:
        vx, vy, vz = ny * uz - nz * uy, nz * ux - nx * uz, nx * uy - ny * ux
    if evidence and chain.swivel_distance_gain != 0.0:
        phi0 = phi0 + chain.swivel_distance_gain * (1.0 - d / (a + b))
    if evidence and qh is not None and chain.hand_swivel_weight > 0.0:
        hx, hy, hz = _qrot(qh, fast["hand_axis"])
        hu, hv = hx * ux + hy * uy + hz * uz, hx * vx + hy * vy + hz * vz
        delta = math.atan2(-hv, -hu) - phi0
        delta = math.atan2(math.sin(delta), math.cos(delta))
        phi0 = phi0 + chain.hand_swivel_weight * math.hypot(hu, hv) * 0.5 * (1.0 + math.cos(delta)) * delta

    phi = phi0
    radius = chain.torso.radius
    u, v = (ux, uy, uz), (vx, vy, vz)
    geometry = (S, C, r, u, v, W, cap0, cap1)
    clearance = _clearance_scalar(geometry, phi) - radius
    if avoid_torso and clearance < 0.0:
        phi, clearance = _swivel_search_scalar(chain, geometry, phi0, clearance)

    cp, sp = math.cos(phi), math.sin(phi)
    wx, wy, wz = cp * ux + sp * vx, cp * uy + sp * vy, cp * uz + sp * vz
    ex, ey, ez = C[0] + r * wx, C[1] + r * wy, C[2] + r * wz
    hinge = (wy * nz - wz * ny, wz * nx - wx * nz, wx * ny - wy * nx)
    Qu = _frame_quat(((ex - sx) / a, (ey - sy) / a, (ez - sz) / a), hinge, fast["upper_frame_q"])
    Qf = _frame_quat(((W[0] - ex) / b, (W[1] - ey) / b, (W[2] - ez) / b), hinge, fast["fore_frame_q"])
    rest_r_f, rest_r_h = fast["rest_r_f"], fast["rest_r_h"]
    R_fbase = _qmul(Qu, rest_r_f)
    rows = pose.rotations
    if qh is None:
        cur = rows[chain.hand]
        cn = math.sqrt(sum(x * x for x in cur))
        qh = _qmul(_qmul(Qf, rest_r_h), (cur[0] / cn, cur[1] / cn, cur[2] / cn, cur[3] / cn))
    elif chain.forearm_twist > 0.0:
        delta = _qmul(_qcmul(Qf, qh), fast["rest_r_h_conjugate"])
        ax = fast["twist_axis"]
        along = delta[1] * ax[0] + delta[2] * ax[1] + delta[3] * ax[2]
        tn = math.sqrt(delta[0] * delta[0] + along * along)
        if tn > 1e-9:
            twist = (delta[0] / tn, along * ax[0] / tn, along * ax[1] / tn, along * ax[2] / tn)
            if chain.forearm_twist < 1.0:
                tw = twist if twist[0] >= 0.0 else tuple(-x for x in twist)
                half = math.atan2(math.sqrt(tw[1] ** 2 + tw[2] ** 2 + tw[3] ** 2), tw[0])
                share_half = half * chain.forearm_twist
                k = math.sin(share_half) / math.sin(half) if half > 1e-12 else chain.forearm_twist
                twist = (math.cos(share_half), tw[1] * k, tw[2] * k, tw[3] * k)
            Qf = _qmul(Qf, twist)
    out = []
    for q, j in zip((_qcmul(R_ubase, Qu), _qcmul(R_fbase, Qf), _qcmul(_qmul(Qf, rest_r_h), qh)), chain.bones):
        q0, q1, q2, q3 = q
        qn = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
        ref = rows[j]
        if q0 * ref[0] + q1 * ref[1] + q2 * ref[2] + q3 * ref[3] < 0.0:
            qn = -qn
        out.append((q0 / qn, q1 / qn, q2 / qn, q3 / qn))
    gx, gy, gz = W[0] - tx, W[1] - ty, W[2] - tz
    err = math.sqrt(gx * gx + gy * gy + gz * gz)
    return out[0], out[1], out[2], phi, err <= chain.reach_tolerance, (ex, ey, ez), W, err, clearance


# -- scalar helpers (tuples of floats) ----------------------------------------------------


def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _dotv(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _reject(a, n):
    k = a[0] * n[0] + a[1] * n[1] + a[2] * n[2]
    return (a[0] - k * n[0], a[1] - k * n[1], a[2] - k * n[2])


_qmul = quat.multiply_tuple
_qcmul = quat.conjugate_multiply_tuple
_qrot = quat.rotate_tuple
_qpoint = quat.transform_point_tuple


def _frame_quat(axis_dir, hinge, local_frame_q):
    """Quaternion (w >= 0) of the rotation taking a local frame onto the world frame
    (axis_dir, hinge, axis_dir x hinge). local_frame_q: the quaternion of the local frame's
    rows as a matrix (`quat.from_matrix(local_frame_T)`), so the rotation is the world
    frame's quaternion times it."""
    a0, a1, a2 = axis_dir
    h0, h1, h2 = hinge
    t0, t1, t2 = a1 * h2 - a2 * h1, a2 * h0 - a0 * h2, a0 * h1 - a1 * h0
    # the quaternion of the matrix with columns (axis_dir, hinge, third) (quat.from_matrix)
    trace = a0 + h1 + t2
    if trace >= a0 and trace >= h1 and trace >= t2:
        s = math.sqrt(1.0 + trace) * 2.0
        fw, fx, fy, fz = 0.25 * s, (h2 - t1) / s, (t0 - a2) / s, (a1 - h0) / s
    elif a0 >= h1 and a0 >= t2:
        s = math.sqrt(1.0 + a0 - h1 - t2) * 2.0
        fw, fx, fy, fz = (h2 - t1) / s, 0.25 * s, (h0 + a1) / s, (t0 + a2) / s
    elif h1 >= t2:
        s = math.sqrt(1.0 + h1 - a0 - t2) * 2.0
        fw, fx, fy, fz = (t0 - a2) / s, (h0 + a1) / s, 0.25 * s, (t1 + h2) / s
    else:
        s = math.sqrt(1.0 + t2 - a0 - h1) * 2.0
        fw, fx, fy, fz = (a1 - h0) / s, (t0 + a2) / s, (t1 + h2) / s, 0.25 * s
    lw, lx, ly, lz = local_frame_q
    qw = fw * lw - fx * lx - fy * ly - fz * lz
    qx = fw * lx + fx * lw + fy * lz - fz * ly
    qy = fw * ly - fx * lz + fy * lw + fz * lx
    qz = fw * lz + fx * ly - fy * lx + fz * lw
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if qw < 0.0:
        n = -n
    return (qw / n, qx / n, qy / n, qz / n)


def _segment_distance_scalar(p0, p1, q0, q1):
    p0x, p0y, p0z = p0
    q0x, q0y, q0z = q0
    d1x, d1y, d1z = p1[0] - p0x, p1[1] - p0y, p1[2] - p0z
    d2x, d2y, d2z = q1[0] - q0x, q1[1] - q0y, q1[2] - q0z
    rx, ry, rz = p0x - q0x, p0y - q0y, p0z - q0z
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    if a <= 1e-18 and e <= 1e-18:
        s = t = 0.0
    elif a <= 1e-18:
        s = 0.0
        t = min(max(f / e, 0.0), 1.0)
    else:
        c = d1x * rx + d1y * ry + d1z * rz
        if e <= 1e-18:
            t = 0.0
            s = min(max(-c / a, 0.0), 1.0)
        else:
            b = d1x * d2x + d1y * d2y + d1z * d2z
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > 1e-18 * (a * e + 1e-30) else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t = 1.0
                s = min(max((b - c) / a, 0.0), 1.0)
    dx = p0x + d1x * s - q0x - d2x * t
    dy = p0y + d1y * s - q0y - d2y * t
    dz = p0z + d1z * s - q0z - d2z * t
    return math.sqrt(dx * dx + dy * dy + dz * dz)


def _clearance_scalar(geometry, phi):
    """Distance (m) of the tested arm segments from the capsule axis at swivel phi."""
    S, C, r, u, v, W, cap0, cap1 = geometry
    cp, sp = math.cos(phi), math.sin(phi)
    E = (C[0] + r * (cp * u[0] + sp * v[0]), C[1] + r * (cp * u[1] + sp * v[1]),
         C[2] + r * (cp * u[2] + sp * v[2]))
    k = UPPER_ARM_TEST_FROM
    s0 = (S[0] + k * (E[0] - S[0]), S[1] + k * (E[1] - S[1]), S[2] + k * (E[2] - S[2]))
    k = FOREARM_TEST_TO
    w1 = (E[0] + k * (W[0] - E[0]), E[1] + k * (W[1] - E[1]), E[2] + k * (W[2] - E[2]))
    return min(_segment_distance_scalar(s0, E, cap0, cap1), _segment_distance_scalar(E, w1, cap0, cap1))


def _swivel_search_scalar(chain, geometry, phi0, clearance0):
    radius = chain.torso.radius
    n_steps = max(1, int(math.ceil(chain.swivel_search_range / SWIVEL_STEP)))
    step = chain.swivel_search_range / n_steps
    best_phi, best = phi0, clearance0
    prev, c_prev = phi0, clearance0
    for k in range(1, n_steps + 1):
        phi = phi0 + k * step
        c = _clearance_scalar(geometry, phi) - radius
        if c >= 0.0:
            # Illinois false position between the last blocked and the first clear angle
            lo, hi, f_lo, f_hi, kept = prev, phi, c_prev, c, 0
            for _ in range(ROOT_STEPS):
                mid = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
                f_mid = _clearance_scalar(geometry, mid) - radius
                if f_mid >= 0.0:
                    if kept > 0:
                        f_lo *= 0.5
                    hi, f_hi, kept = mid, f_mid, 1
                else:
                    if kept < 0:
                        f_hi *= 0.5
                    lo, f_lo, kept = mid, f_mid, -1
            return hi, _clearance_scalar(geometry, hi) - radius
        if c > best:
            best_phi, best = phi, c
        prev, c_prev = phi, c
    # Nothing clears: the least penetrating angle, refined between its grid neighbours.
    lo = max(phi0, best_phi - step)
    hi = min(phi0 + n_steps * step, best_phi + step)
    for _ in range(GOLDEN_STEPS):
        m1 = hi - INV_GOLDEN * (hi - lo)
        m2 = lo + INV_GOLDEN * (hi - lo)
        if _clearance_scalar(geometry, m1) < _clearance_scalar(geometry, m2):
            lo = m1
        else:
            hi = m2
    phi = 0.5 * (lo + hi)
    return phi, _clearance_scalar(geometry, phi) - radius
