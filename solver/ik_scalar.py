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
    ancestors, parents = fast["ancestors"], fast["ancestor_parents"]
    rest_t, rest_r = fast["ancestor_rest_t"], fast["ancestor_rest_r"]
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

    # Forward kinematics of the arm's ancestors (spine, clavicle) only.
    local_rots = rotations[fast["ancestor_index"]].tolist()
    local_locs = None
    if translations is not None:
        translations = np.asarray(translations, dtype=float)
        if translations.shape != (n_joints, 3):
            raise SolverError(f"pose translations must have shape ({n_joints}, 3), got {translations.shape}")
        local_locs = translations[fast["ancestor_index"]].tolist()
    world = {}
    for k, j in enumerate(ancestors):
        q = local_rots[k]
        qn = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        if not qn > 1e-12:
            raise SolverError(f"pose rotation of '{sk.names[j]}' is not a valid quaternion")
        q = (q[0] / qn, q[1] / qn, q[2] / qn, q[3] / qn)
        rr = rest_r[k]
        t = rest_t[k]
        if local_locs is not None:
            t = _add(t, _qrot(rr, local_locs[k]))
        lr = _qmul(rr, q)
        pj = parents[k]
        if pj < 0:
            world[j] = (t, lr)
        else:
            pp, pr = world[pj]
            world[j] = (_add(pp, _qrot(pr, t)), _qmul(pr, lr))

    Pp, Rp = world[fast["parent"]]
    offset_u = fast["rest_t_u"]
    if local_locs is not None:
        offset_u = _add(offset_u, _qrot(fast["rest_r_u"], translations[chain.upper_arm].tolist()))
    S = _add(Pp, _qrot(Rp, offset_u))
    R_ubase = _qmul(Rp, fast["rest_r_u"])
    bp, br = world[fast["cap_bottom_joint"]]
    tp, trr = world[fast["cap_top_joint"]]
    cap0 = _add(bp, _qrot(br, fast["cap_bottom_offset"]))
    cap1 = _add(tp, _qrot(trr, fast["cap_top_offset"]))
    fwd = _qrot(world[fast["chest"]][1], fast["body_forward"])

    a, b = chain.upper_length, chain.lower_length
    D = (tx - S[0], ty - S[1], tz - S[2])
    d_raw = math.sqrt(D[0] * D[0] + D[1] * D[1] + D[2] * D[2])
    if d_raw > 1e-9:
        n = (D[0] / d_raw, D[1] / d_raw, D[2] / d_raw)
    else:
        n = fwd
    d = min(max(d_raw, fast["lo"]), fast["hi"])
    c = (a * a - b * b + d * d) / (2.0 * d)
    r = math.sqrt(max(a * a - c * c, 0.0))
    C = (S[0] + n[0] * c, S[1] + n[1] * c, S[2] + n[2] * c)
    W = (S[0] + n[0] * d, S[1] + n[1] * d, S[2] + n[2] * d)
    down = fast["world_down"]
    nd = _dotv(n, down)
    blend = VERTICAL_REFERENCE_BLEND * nd
    g = (down[0] - blend * fwd[0], down[1] - blend * fwd[1], down[2] - blend * fwd[2])
    u = _reject(g, n)
    ul = _norm(u)
    if ul <= 1e-9:
        u = _reject(fwd, n)
        ul = _norm(u)
        if ul <= 1e-9:
            u = _cross(n, (down[0] + fwd[0], down[1] + fwd[1], down[2] + fwd[2]))
            ul = _norm(u)
    u = (u[0] / ul, u[1] / ul, u[2] / ul)
    v = _cross(n, u)
    if chain.side != "L":
        v = (-v[0], -v[1], -v[2])
    if swivel is None and chain.swivel_distance_gain != 0.0:
        phi0 = phi0 + chain.swivel_distance_gain * (1.0 - d / (a + b))
    if swivel is None and target_rotation is not None and chain.hand_swivel_weight > 0.0:
        h = _qrot(qh, fast["hand_axis"])
        hu, hv = _dotv(h, u), _dotv(h, v)
        delta = math.atan2(-hv, -hu) - phi0
        delta = math.atan2(math.sin(delta), math.cos(delta))
        phi0 = phi0 + chain.hand_swivel_weight * math.hypot(hu, hv) * 0.5 * (1.0 + math.cos(delta)) * delta

    phi = phi0
    radius = chain.torso.radius
    geometry = (S, C, r, u, v, W, cap0, cap1)
    clearance = _clearance_scalar(geometry, phi) - radius
    if avoid_torso and clearance < 0.0:
        phi, clearance = _swivel_search_scalar(chain, geometry, phi0, clearance)

    cp, sp = math.cos(phi), math.sin(phi)
    wdir = (cp * u[0] + sp * v[0], cp * u[1] + sp * v[1], cp * u[2] + sp * v[2])
    E = (C[0] + r * wdir[0], C[1] + r * wdir[1], C[2] + r * wdir[2])
    hinge = _cross(wdir, n)
    e_dir = ((E[0] - S[0]) / a, (E[1] - S[1]) / a, (E[2] - S[2]) / a)
    f_dir = ((W[0] - E[0]) / b, (W[1] - E[1]) / b, (W[2] - E[2]) / b)
    Qu = _frame_quat(e_dir, hinge, fast["upper_frame_T"])
    Qf = _frame_quat(f_dir, hinge, fast["fore_frame_T"])
    rest_r_f, rest_r_h = fast["rest_r_f"], fast["rest_r_h"]
    R_fbase = _qmul(Qu, rest_r_f)
    if target_rotation is None:
        cur = rotations[chain.hand].tolist()
        cn = math.sqrt(sum(x * x for x in cur))
        if not cn > 1e-12:
            raise SolverError(f"pose rotation of '{sk.names[chain.hand]}' is not a valid quaternion")
        qh = _qmul(_qmul(Qf, rest_r_h), (cur[0] / cn, cur[1] / cn, cur[2] / cn, cur[3] / cn))
    elif chain.forearm_twist > 0.0:
        delta = _qmul(_qmul(_qconj(Qf), qh), _qconj(rest_r_h))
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
    q_u = _qnormalize(_qmul(_qconj(R_ubase), Qu))
    q_f = _qnormalize(_qmul(_qconj(R_fbase), Qf))
    q_h = _qnormalize(_qmul(_qconj(_qmul(Qf, rest_r_h)), qh))
    current = rotations[fast["bone_index"]].tolist()
    out = []
    for q, ref in zip((q_u, q_f, q_h), current):
        if q[0] * ref[0] + q[1] * ref[1] + q[2] * ref[2] + q[3] * ref[3] < 0.0:
            q = (-q[0], -q[1], -q[2], -q[3])
        out.append(q)
    err = math.sqrt((W[0] - tx) ** 2 + (W[1] - ty) ** 2 + (W[2] - tz) ** 2)
    return ArmSolution(np.array(out), chain.bones, phi, err <= chain.reach_tolerance,
                       np.array(E), np.array(W), err, clearance)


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
_qconj = quat.conjugate_tuple
_qnormalize = quat.normalize_tuple
_qrot = quat.rotate_tuple


def _frame_quat(axis_dir, hinge, local_frame_T):
    """Quaternion of the rotation taking a local frame (rows of local_frame_T) onto the
    world frame (axis_dir, hinge, axis_dir x hinge)."""
    third = _cross(axis_dir, hinge)
    (l00, l01, l02), (l10, l11, l12), (l20, l21, l22) = local_frame_T
    # M = [axis_dir hinge third] (columns) @ L^T
    m00 = axis_dir[0] * l00 + hinge[0] * l10 + third[0] * l20
    m01 = axis_dir[0] * l01 + hinge[0] * l11 + third[0] * l21
    m02 = axis_dir[0] * l02 + hinge[0] * l12 + third[0] * l22
    m10 = axis_dir[1] * l00 + hinge[1] * l10 + third[1] * l20
    m11 = axis_dir[1] * l01 + hinge[1] * l11 + third[1] * l21
    m12 = axis_dir[1] * l02 + hinge[1] * l12 + third[1] * l22
    m20 = axis_dir[2] * l00 + hinge[2] * l10 + third[2] * l20
    m21 = axis_dir[2] * l01 + hinge[2] * l11 + third[2] * l21
    m22 = axis_dir[2] * l02 + hinge[2] * l12 + third[2] * l22
    trace = m00 + m11 + m22
    if trace >= m00 and trace >= m11 and trace >= m22:
        s = math.sqrt(1.0 + trace) * 2.0
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 >= m11 and m00 >= m22:
        s = math.sqrt(1.0 + m00 - m11 - m22) * 2.0
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 >= m22:
        s = math.sqrt(1.0 + m11 - m00 - m22) * 2.0
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = math.sqrt(1.0 + m22 - m00 - m11) * 2.0
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    q = _qnormalize(q)
    return q if q[0] >= 0.0 else (-q[0], -q[1], -q[2], -q[3])


def _segment_distance_scalar(p0, p1, q0, q1):
    d1 = (p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2])
    d2 = (q1[0] - q0[0], q1[1] - q0[1], q1[2] - q0[2])
    r = (p0[0] - q0[0], p0[1] - q0[1], p0[2] - q0[2])
    a = _dotv(d1, d1)
    e = _dotv(d2, d2)
    f = _dotv(d2, r)
    if a <= 1e-18 and e <= 1e-18:
        s = t = 0.0
    elif a <= 1e-18:
        s = 0.0
        t = min(max(f / e, 0.0), 1.0)
    else:
        c = _dotv(d1, r)
        if e <= 1e-18:
            t = 0.0
            s = min(max(-c / a, 0.0), 1.0)
        else:
            b = _dotv(d1, d2)
            denom = a * e - b * b
            s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > 1e-18 * (a * e + 1e-30) else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t = 0.0
                s = min(max(-c / a, 0.0), 1.0)
            elif t > 1.0:
                t = 1.0
                s = min(max((b - c) / a, 0.0), 1.0)
    dx = p0[0] + d1[0] * s - q0[0] - d2[0] * t
    dy = p0[1] + d1[1] * s - q0[1] - d2[1] * t
    dz = p0[2] + d1[2] * s - q0[2] - d2[2] * t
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
