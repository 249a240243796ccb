"""Inverse-blending benchmark: the paper's reaching evaluation (§5, Fig. 5) and two more.

Run `python tests/benchmarks/bench_solver.py`. Builds, reproducibly, a reaching cluster of
16 example motions on the sample humanoid: minimum-jerk wrist paths toward 16 goals spread
over the reachable front volume of the right arm (a jittered 4 x 4 azimuth / elevation
layout around the shoulder, near and far reach distances alternating like a checkerboard,
placed without reference to the goal sphere), solved per frame with the analytic arm IK, with per-example swivel, timing
and spine lean. Then 114 goals spread evenly over a spherical cap of radius 0.8 m in
front of the character (the sphere's centre behind the shoulder, so the cap is within
reach; the cap is the largest one around the examples' mean direction that fits in
their angular coverage, so its rim runs along the coverage's edge, as in Fig. 5) are solved with RBF interpolation alone and with inverse blending under each
optimizer (k = 8, 3-DOF position at the final frame). Numbers are reported over all 114
goals (the bars) and separately for the inner goals and those in the cap's outer band
(its border). Also a pointing cluster (2-DOF pointing constraint) and a pouring cluster
(planar + height range).

Prints a table, writes out/bench/solver.json and the two Fig. 5-style error maps to
out/bench/solver_error_maps.png. Timings are reported, never asserted.
"""

import json
import math
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

import solver  # noqa: E402
from sample_rigs import humanoid  # noqa: E402
from solver import quat  # noqa: E402
from solver.ik import ArmChain, solve_arm_batch  # noqa: E402

OUT = ROOT / "out" / "bench"
FPS = 30.0
K = 8
SPHERE_RADIUS = 0.8
# The goal sphere's centre sits behind the right shoulder so that its front cap lies
# within the arm's reach (as in Fig. 5, the surface is "within reach of the character").
SPHERE_CENTRE_BEHIND = 0.45
N_GOALS = 114
# The 16 example goals: a jittered 4 x 4 layout in azimuth / elevation seen from the right
# shoulder (azimuth + = toward the character's right, 0 = straight ahead, -Y), each at its
# own reach distance: the reachable front volume of the right arm (0.54 m long), laid out
# without reference to the goal sphere.
EXAMPLE_AZIMUTH_DEG = (-30.0, 40.0)
EXAMPLE_ELEVATION_DEG = (-40.0, 15.0)
EXAMPLE_REACH_M = (0.30, 0.50)  # near and far reach distances from the shoulder (m)
EXAMPLE_REACH_JITTER_M = 0.02
BORDER_BAND = 0.8  # goals beyond this share of the cap's half angle count as "border"
EXAMPLE_JITTER = 0.3  # of a cell, each way

ALL_METHODS = ("rbf", "lm", "nelder_mead", "coordinate_search", "hill_climbing", "gradient_descent")
LABELS = {
    "rbf": "RBF alone",
    "lm": "IB Levenberg-Marquardt (default)",
    "nelder_mead": "IB scipy Nelder-Mead",
    "coordinate_search": "IB SmartBody coordinate search",
    "hill_climbing": "IB steepest-ascent hill climbing",
    "gradient_descent": "IB projected gradient descent",
}


# ---------------------------------------------------------------------------------------
# Example motions
# ---------------------------------------------------------------------------------------


def min_jerk(s):
    return s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)


def rest_world_rotations(skeleton):
    return quat.from_matrix(skeleton.rest_matrices[:, :3, :3])


def about_world_axis(rest_world, joint, axis, angle):
    """Local rotation of `joint` turning it by `angle` about a world axis (rest frame)."""
    q = quat.from_axis_angle(np.broadcast_to(axis, np.shape(angle) + (3,)), angle)
    r = rest_world[joint]
    return quat.multiply(quat.multiply(quat.conjugate(r), q), r)


class Rig:
    def __init__(self):
        self.skeleton = solver.skeleton_from_bone_table(*humanoid.bone_table())
        self.arm = ArmChain.from_skeleton(self.skeleton, "upper_arm.R", "forearm.R", "hand.R")
        self.rest_world = rest_world_rotations(self.skeleton)
        rest = self.skeleton.rest_matrices
        self.shoulder = rest[self.skeleton.index("upper_arm.R"), :3, 3]
        self.spine = [self.skeleton.index(n) for n in ("spine_01", "spine_02", "spine_03")]


def make_reach_motion(rig, start, goal, rng, duration, hand_rotation=None, name=""):
    """One example: min-jerk wrist path start -> goal, spine lean, swivel; ends at the goal."""
    sk = rig.skeleton
    n = int(round(duration * FPS)) + 1
    s = np.linspace(0.0, 1.0, n)
    # Human-like timing: the peak velocity comes earlier or later from take to take.
    warp = s ** rng.uniform(0.8, 1.25)
    phase = min_jerk(warp)
    arc = 4.0 * phase * (1.0 - phase)
    bump = np.array([0.0, -rng.uniform(0.02, 0.07), rng.uniform(0.02, 0.08)])
    path = start + (goal - start) * phase[:, None] + arc[:, None] * bump
    rotations = np.tile(quat.IDENTITY, (n, sk.n_joints, 1))
    # Lean toward the goal (about the horizontal axis across the goal's direction) and
    # turn toward it (about world Z), spread over the three spine joints; the farther the
    # goal, the more lean, as people do.
    reach = np.linalg.norm(goal - rig.shoulder)
    lean = math.radians(rng.uniform(2.0, 6.0) + 60.0 * max(reach - 0.40, 0.0)) * phase
    toward = (goal - rig.shoulder) * np.array([1.0, 1.0, 0.0])
    lean_axis = np.cross([0.0, 0.0, 1.0], toward / np.linalg.norm(toward))
    # R_z(a) turns the front (-Y) to (sin a, -cos a, 0): a quarter of the goal's azimuth.
    azimuth = math.atan2(toward[0], -toward[1])
    turn = (math.radians(rng.uniform(-4.0, 4.0)) + 0.25 * azimuth) * phase
    for j in rig.spine:
        q_lean = about_world_axis(rig.rest_world, j, lean_axis, lean / 3.0)
        q_turn = about_world_axis(rig.rest_world, j, np.array([0.0, 0.0, 1.0]), turn / 3.0)
        rotations[:, j] = quat.multiply(q_turn, q_lean)
    # The hips shift forward a little as the body leans.
    shift = np.array([0.0, -1.0, 0.0]) * (0.03 * np.sin(lean))[:, None]
    root = quat.rotate(quat.conjugate(rig.skeleton.rest_rotations[0]), shift)
    swivel = math.radians(rng.uniform(5.0, 40.0)) + math.radians(rng.uniform(-8.0, 8.0)) * phase
    targets_rot = None
    if hand_rotation is not None:
        targets_rot = quat.slerp(np.broadcast_to(hand_rotation[0], (n, 4)),
                                 np.broadcast_to(hand_rotation[1], (n, 4)), phase)
    translations = np.zeros((n, sk.n_joints, 3))
    translations[:, 0] = root
    sol = solve_arm_batch(rig.arm, rotations, path, targets_rot, translations, swivel=swivel)
    rotations = sol.pose(rotations)
    return solver.MotionClip(sk, rotations, root, FPS, n - 1, None, name)


def cap_directions(n, half_angle, axis):
    """n unit vectors spread evenly (equal area, golden-angle spiral) over a cap."""
    i = np.arange(n) + 0.5
    cos_t = 1.0 - i / n * (1.0 - math.cos(half_angle))
    theta = np.arccos(cos_t)
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    local = np.stack((np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)), axis=-1)
    return _frame(axis) @ local.T


def _frame(axis):
    """Columns (u, v, axis): an orthonormal frame whose third axis is `axis`."""
    z = axis / np.linalg.norm(axis)
    u = np.cross([0.0, 0.0, 1.0], z)
    u /= np.linalg.norm(u)
    v = np.cross(z, u)
    return np.stack((u, v, z), axis=-1)


def ring_directions(half_angle, axis, counts=(1, 5, 10)):
    """1 + 5 + 10 directions on rings out to `half_angle` around `axis`."""
    out = []
    for ring, count in enumerate(counts):
        theta = half_angle * ring / (len(counts) - 1)
        for j in range(count):
            phi = 2.0 * math.pi * j / count + 0.3 * ring
            out.append((math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)))
    return (_frame(axis) @ np.array(out).T).T


def sphere_centre(rig):
    return rig.shoulder + np.array([0.0, SPHERE_CENTRE_BEHIND, 0.0])


def front_direction(azimuth, elevation):
    """Unit vector seen from the shoulder: azimuth + toward the character's right (-X),
    0 straight ahead (-Y); elevation + up."""
    return np.array([-math.sin(azimuth) * math.cos(elevation), -math.cos(azimuth) * math.cos(elevation),
                     math.sin(elevation)])


def reaching_example_goals(rig, seed=3):
    """16 wrist goals over the reachable front volume: a jittered 4 x 4 azimuth / elevation
    layout around the right shoulder at varied reach distances (reproducible)."""
    rng = np.random.default_rng(seed)
    az0, az1 = (math.radians(a) for a in EXAMPLE_AZIMUTH_DEG)
    el0, el1 = (math.radians(e) for e in EXAMPLE_ELEVATION_DEG)
    daz, del_ = (az1 - az0) / 3.0, (el1 - el0) / 3.0
    goals = []
    for row in range(4):
        for col in range(4):
            az = az0 + col * daz + rng.uniform(-EXAMPLE_JITTER, EXAMPLE_JITTER) * daz
            el = el0 + row * del_ + rng.uniform(-EXAMPLE_JITTER, EXAMPLE_JITTER) * del_
            # near and far examples alternate like a checkerboard, so every part of the
            # front volume has examples at both ends of the arm's reach
            near, far = EXAMPLE_REACH_M
            reach = (near if (row + col) % 2 == 0 else far) + rng.uniform(-EXAMPLE_REACH_JITTER_M, EXAMPLE_REACH_JITTER_M)
            goals.append(rig.shoulder + reach * front_direction(az, el))
    return np.array(goals), rng


def reaching_cluster(rig, seed=3):
    goals, rng = reaching_example_goals(rig, seed)
    start = rig.shoulder + np.array([-0.04, -0.06, -0.50])
    return [make_reach_motion(rig, start, goal, rng, rng.uniform(0.9, 1.5), name=f"reach_{i:02d}")
            for i, goal in enumerate(goals)]


def _convex_hull_2d(points):
    """Vertices (counter-clockwise) of the convex hull of 2-D points (monotone chain)."""
    pts = sorted(map(tuple, points))

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


class GoalCap:
    """The 114 goals on the 0.8 m sphere, and which of them the examples cover.

    Axis: toward the mean direction of the example ends seen from the sphere's centre.
    Half angle: the largest cap around that axis that fits inside the examples' angular
    coverage (the circle inscribed in the convex hull of their directions), i.e. the part
    of the sphere the cluster was demonstrated for; its rim runs along the edge of that
    coverage, where Fig. 5 shows the errors. Goals in the outer band of the cap (beyond
    BORDER_BAND of its half angle) are reported as "border", the others as "inside";
    `in_hull` says which goals lie in the volume the example ends span (interpolation)."""

    def __init__(self, rig, example_ends, n=N_GOALS):
        from scipy.spatial import Delaunay

        self.centre = sphere_centre(rig)
        dirs = example_ends - self.centre
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        axis = dirs.mean(axis=0)
        self.axis = axis / np.linalg.norm(axis)
        self.frame = _frame(self.axis)
        angles = np.arccos(np.clip(dirs @ self.axis, -1.0, 1.0))
        local = dirs @ self.frame
        plane = local[:, :2] / local[:, 2:3]  # gnomonic projection: the axis at the origin
        hull = _convex_hull_2d(plane)
        edges = np.roll(hull, -1, axis=0) - hull
        # distance from the origin to each hull edge's line: the inscribed circle's radius
        distances = np.abs(edges[:, 0] * hull[:, 1] - edges[:, 1] * hull[:, 0]) / np.linalg.norm(edges, axis=1)
        self.half_angle = float(np.arctan(distances.min()))
        self.example_angles_deg = np.degrees(angles)
        directions = cap_directions(n, self.half_angle, self.axis).T
        self.goals = self.centre + SPHERE_RADIUS * directions
        goal_angles = np.arccos(np.clip(directions @ self.axis, -1.0, 1.0))
        self.inside = goal_angles <= BORDER_BAND * self.half_angle
        self.in_hull = Delaunay(example_ends).find_simplex(self.goals) >= 0


def hand_rotation_pointing(rig, direction):
    """World rotation of hand.R whose bone axis (local +Y) points along `direction`."""
    h = rig.skeleton.index("hand.R")
    rest = rig.rest_world[h]
    along = quat.rotate(rest, [0.0, 1.0, 0.0])
    return quat.multiply(quat.between_vectors(along, direction), rest)


POINT_DISTANCE = 3.0


def pointing_cluster(rig, seed=5):
    rng = np.random.default_rng(seed)
    dirs = ring_directions(math.radians(40.0), np.array([-0.3, -1.0, 0.05]))
    start = rig.shoulder + np.array([-0.04, -0.06, -0.50])
    h = rig.skeleton.index("hand.R")
    rest_hand = rig.rest_world[h]
    clips = []
    for i, d in enumerate(dirs):
        far = rig.shoulder + POINT_DISTANCE * d
        wrist = rig.shoulder + rng.uniform(0.40, 0.46) * d + np.array([0.0, 0.0, -0.05])
        end_rot = hand_rotation_pointing(rig, far - wrist)
        start_rot = quat.multiply(quat.from_axis_angle([1.0, 0.0, 0.0], -1.2), rest_hand)
        clips.append(make_reach_motion(rig, start, wrist, rng, rng.uniform(0.8, 1.3),
                                       (start_rot, end_rot), name=f"point_{i:02d}"))
    return clips


def pointing_targets(rig):
    return rig.shoulder + POINT_DISTANCE * cap_directions(64, math.radians(30.0), np.array([-0.3, -1.0, 0.05])).T


TABLE_HEIGHT = 0.95
POUR_RANGE = (0.12, 0.30)  # acceptable wrist height above the container's rim (m)


def pouring_cluster(rig, seed=7):
    """16 pours over a 4 x 4 grid in front of the right shoulder, wrist 0.14-0.32 m above
    the table, the hand tilted as if pouring."""
    rng = np.random.default_rng(seed)
    start = rig.shoulder + np.array([-0.04, -0.06, -0.50])
    h = rig.skeleton.index("hand.R")
    rest_hand = rig.rest_world[h]
    sx = rig.shoulder[0]
    clips = []
    grid = [(sx + x, y) for x in (-0.15, -0.05, 0.05, 0.15) for y in (-0.22, -0.29, -0.36, -0.43)]
    for i, (x, y) in enumerate(grid):
        wrist = np.array([x + rng.uniform(-0.02, 0.02), y + rng.uniform(-0.02, 0.02),
                          TABLE_HEIGHT + rng.uniform(0.14, 0.32)])
        tilt = quat.from_axis_angle([0.0, 1.0, 0.0], rng.uniform(0.6, 1.1))
        end_rot = quat.multiply(tilt, rest_hand)
        clips.append(make_reach_motion(rig, start, wrist, rng, rng.uniform(0.9, 1.4),
                                       (rest_hand, end_rot), name=f"pour_{i:02d}"))
    return clips


def pouring_targets(rig):
    """64 container rims on the table, inside the area the pours cover."""
    sx = rig.shoulder[0]
    xs, ys = np.meshgrid(np.linspace(sx - 0.12, sx + 0.12, 8), np.linspace(-0.25, -0.40, 8))
    return np.stack((xs.ravel(), ys.ravel(), np.full(xs.size, TABLE_HEIGHT)), axis=-1)


# ---------------------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------------------


def summarise(errors, times_s, iterations, batch_s, unit="mm"):
    """Statistics of per-goal errors (m, or rad with unit="mrad"), every solve time
    (any shape: all repeats x goals), iterations and the batch time (s)."""
    e = np.asarray(errors) * 1e3
    t = np.asarray(times_s).ravel() * 1e3
    out = {
        f"mean_{unit}": float(np.mean(e)), f"median_{unit}": float(np.median(e)),
        f"p95_{unit}": float(np.percentile(e, 95)), f"max_{unit}": float(np.max(e)),
    }
    if unit == "mm":
        out["under_1cm"] = float(np.mean(e < 10.0))
    else:
        out["under_10mrad"] = float(np.mean(e < 10.0))
    out.update({
        "solve_ms_median": float(np.median(t)), "solve_ms_p95": float(np.percentile(t, 95)),
        "iterations_median": float(np.median(iterations)), "batch_ms": float(batch_s * 1e3),
    })
    return out


def run_case(blender, targets, methods, repeats, unit="mm", subsets=None):
    """Every method solves every target `repeats` times (single solves) and the whole batch
    `repeats` times: solve_ms_* are over all of those solves, batch_ms their median.
    subsets: {name: boolean mask over targets} summarised separately (same runs)."""
    results = {}
    per_goal = {}
    subset_results = {name: {} for name in (subsets or {})}
    for method in methods:
        times = np.full((repeats, len(targets)), np.inf)
        errors = iterations = None
        blender.solve(targets[0], method=method)  # warm-up (imports, caches)
        for rep in range(repeats):
            errs, its = [], []
            for i, target in enumerate(targets):
                res = blender.solve(target, method=method)
                times[rep, i] = res.time_s
                errs.append(res.error)
                its.append(res.iterations)
            errors, iterations = np.array(errs), np.array(its)
        batch_times = []
        for _ in range(repeats):
            batch = blender.solve_batch(targets, method=method)
            batch_times.append(batch.time_s)
        batch_s = float(np.median(batch_times))
        results[method] = summarise(errors, times, iterations, batch_s, unit)
        batch_err = np.max(batch.errors, axis=1)
        results[method][f"batch_max_diff_{unit}"] = float(np.max(np.abs(batch_err - errors)) * 1e3)
        per_goal[method] = errors
        for name, mask in (subsets or {}).items():
            if np.any(mask):
                # batch_ms stays the whole batch's: a batch is not split by region
                subset_results[name][method] = summarise(errors[mask], times[:, mask], iterations[mask],
                                                         batch_s, unit)
                subset_results[name][method]["goals"] = int(np.sum(mask))
    if subsets:
        return results, per_goal, subset_results
    return results, per_goal


def follow_path(blender, cap, n=120):
    """Interactive re-solving: a target gliding over the cap, each solve warm-started."""
    t = np.linspace(0.0, 1.0, n)
    angle = cap.half_angle * 0.8
    local = np.stack((np.sin(angle * np.sin(2 * np.pi * t)), np.sin(angle * np.sin(4 * np.pi * t) * 0.6),
                      np.ones(n)), axis=-1)
    local /= np.linalg.norm(local, axis=-1, keepdims=True)
    targets = cap.centre + SPHERE_RADIUS * (local @ cap.frame.T)
    previous = None
    times, errors, iterations = [], [], []
    for target in targets:
        previous = blender.solve(target, warm_start=previous)
        times.append(previous.time_s)
        errors.append(previous.error)
        iterations.append(previous.iterations)
    out = summarise(errors, times, iterations, sum(times))
    out["total_ms"] = out.pop("batch_ms")
    out["frames"] = n
    return out


def print_table(case, results, unit="mm"):
    print(f"\n== {case} ==")
    share = "under_1cm" if unit == "mm" else "under_10mrad"
    head = (f"{'method':36s} {'mean':>8s} {'median':>8s} {'p95':>8s} {'max':>8s} "
            f"{'<1cm' if unit == 'mm' else '<10mrad':>7s} {'ms med':>8s} {'ms p95':>8s} {'iter':>6s} {'batch ms':>9s}")
    print(head)
    print("-" * len(head))
    for method, r in results.items():
        print(f"{LABELS[method]:36s} {r['mean_' + unit]:8.3f} {r['median_' + unit]:8.4f} {r['p95_' + unit]:8.3f} "
              f"{r['max_' + unit]:8.2f} {100 * r[share]:6.1f}% {r['solve_ms_median']:8.3f} "
              f"{r['solve_ms_p95']:8.3f} {r['iterations_median']:6.0f} {r['batch_ms']:9.2f}")
    print(f"(errors in {unit}; times per solve in ms, over every repeat; batch: median of the repeats)")


def reached_positions(blender, goals, method, effector="hand.R"):
    """Where the blended motion's wrist actually is at the param frame, per goal."""
    sk = blender.cluster.skeleton
    out = []
    for goal in goals:
        result = blender.solve(goal, method=method)
        rotations, root = blender.blend_param_pose(result)
        translations = np.zeros((sk.n_joints, 3))
        translations[0] = root
        out.append(sk.fk_effector(rotations, effector, translations)[0])
    return np.array(out)


def draw_error_maps(cap, goals, reached, example_ends, rbf_err, ib_err, path):
    """Like the paper's Fig. 5: a mesh over the positions actually reached (goal layout's
    triangles), each triangle coloured by its vertices' mean error."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.tri import Triangulation

    frame = cap.frame
    centre = cap.centre

    def project(points):
        local = (points - centre) @ frame
        return local[:, 0], local[:, 1]

    gx, gy = project(goals)
    triangles = Triangulation(gx, gy).triangles
    ex, ey = project(example_ends)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5), constrained_layout=True)
    vmax = max(float(np.max(rbf_err)) * 1e3, 1.0)
    for ax, err, title, at in ((axes[0], rbf_err, "RBF interpolation alone", reached["rbf"]),
                               (axes[1], ib_err, "inverse blending (LM)", reached["lm"])):
        rx, ry = project(at)
        tri = Triangulation(rx, ry, triangles)
        face = np.mean((err * 1e3)[triangles], axis=1)
        pc = ax.tripcolor(tri, facecolors=face, cmap="viridis", vmin=0.0, vmax=vmax, edgecolors="k", linewidth=0.2)
        ax.plot(gx[cap.inside], gy[cap.inside], "o", color="gold", markersize=3,
                label=f"inner goals ({int(cap.inside.sum())})")
        ax.plot(gx[~cap.inside], gy[~cap.inside], "x", color="red", markersize=4,
                label=f"goals in the outer band ({int((~cap.inside).sum())})")
        ax.plot(ex, ey, "o", color="0.5", markersize=6, markeredgecolor="k", label="example ends (16)")
        ax.set_title(f"{title}: mean {np.mean(err) * 1e3:.2f} mm, max {np.max(err) * 1e3:.1f} mm")
        ax.set_aspect("equal")
        ax.set_xlabel("across the cap (m, at the sphere's centre plane; + = the character's left)")
        ax.set_ylabel("up the cap (m)")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.colorbar(pc, ax=axes, label="distance error at the final frame (mm)", shrink=0.8)
    fig.suptitle("Reaching cluster, 16 examples, k = 8, goals on a 0.8 m sphere (cf. paper Fig. 5): "
                 "mesh over the reached wrist positions")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(repeats=3):
    t_start = time.perf_counter()
    OUT.mkdir(parents=True, exist_ok=True)
    rig = Rig()
    report = {
        "machine": {"note": "2-core machine, shared; timings are noisy"},
        "units": {
            "reaching": "errors in mm (wrist distance to the goal at the final frame), over all 114 goals; "
                        "reaching_inside / reaching_border: the inner goals / those in the cap's outer band",
            "pointing": "errors in milliradians (chordal pointing angle): *_mrad keys",
            "pouring": "errors in mm (largest of planar distance and height-range violation)",
            "timing": "solve_ms_*: over every single solve of every repeat; batch_ms: median of the repeats "
                      f"({repeats} for every method)",
        },
    }

    t0 = time.perf_counter()
    clips = reaching_cluster(rig)
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    reach = solver.InverseBlender(solver.Cluster(clips, "reach"), solver.PositionConstraint("hand.R"), k=K)
    prepare_s = time.perf_counter() - t0
    ends = reach.example_world["hand.R"][:, 0, :]
    cap = GoalCap(rig, ends)
    goals = cap.goals
    results, per_goal, regions = run_case(reach, goals, ALL_METHODS, repeats,
                                          subsets={"inside": cap.inside, "border": ~cap.inside})
    report["reaching"] = results
    report["reaching_inside"] = regions["inside"]
    report["reaching_border"] = regions["border"]
    reach_from_shoulder = np.linalg.norm(goals - rig.shoulder, axis=1)
    report["reaching_setup"] = {
        "examples": len(clips), "goals": len(goals), "k": K,
        "goals_inside": int(cap.inside.sum()), "goals_at_border": int((~cap.inside).sum()),
        "goals_in_examples_hull": int(cap.in_hull.sum()),
        "cap_half_angle_deg": math.degrees(cap.half_angle),
        "example_angles_from_cap_axis_deg": [float(a) for a in cap.example_angles_deg],
        "goal_distance_from_shoulder_m": [float(reach_from_shoulder.min()), float(reach_from_shoulder.max())],
        "example_distance_from_shoulder_m": [float(d) for d in np.linalg.norm(ends - rig.shoulder, axis=1)],
        "generate_examples_s": build_s, "prepare_cluster_ms": prepare_s * 1e3}
    print(f"goal cap: half angle {math.degrees(cap.half_angle):.1f} deg, {int(cap.inside.sum())} goals inside, "
          f"{int((~cap.inside).sum())} in its outer band (border), {int(cap.in_hull.sum())} in the examples' hull; goals {reach_from_shoulder.min():.2f}-"
          f"{reach_from_shoulder.max():.2f} m from the shoulder")
    print_table("reaching: 16 examples, 114 goals on a 0.8 m sphere, k = 8, 3-DOF position (all goals)", results)
    print_table(f"reaching: the {int(cap.inside.sum())} inner goals", regions["inside"])
    print_table(f"reaching: the {int((~cap.inside).sum())} goals in the cap's outer band (border)", regions["border"])
    reached = {m: reached_positions(reach, goals, m) for m in ("rbf", "lm")}
    draw_error_maps(cap, goals, reached, ends, per_goal["rbf"], per_goal["lm"], OUT / "solver_error_maps.png")

    report["reaching_follow"] = follow_path(reach, cap)
    f = report["reaching_follow"]
    print(f"\nlive follow (warm starts along a 120-frame path over the cap): median "
          f"{f['solve_ms_median']:.3f} ms, p95 {f['solve_ms_p95']:.3f} ms, median iterations "
          f"{f['iterations_median']:.0f}, max error {f['max_mm']:.3f} mm")

    pointing = solver.InverseBlender(
        solver.Cluster(pointing_cluster(rig), "point"),
        solver.PointingConstraint("index_03.R", axis=(0.0, 1.0, 0.0)), k=K)
    results, _ = run_case(pointing, pointing_targets(rig), ("rbf", "lm", "nelder_mead", "coordinate_search"), repeats,
                          unit="mrad")
    report["pointing"] = results
    print_table("pointing: 16 examples, 64 far targets, k = 8, 2-DOF pointing (errors: chordal mrad)", results,
                unit="mrad")

    pouring = solver.InverseBlender(
        solver.Cluster(pouring_cluster(rig), "pour"),
        [solver.PlanarConstraint("hand.R"), solver.HeightRangeConstraint("hand.R", *POUR_RANGE)], k=K)
    tg = pouring_targets(rig)
    results, _ = run_case(pouring, np.concatenate((tg, tg), axis=1), ("rbf", "lm", "nelder_mead", "coordinate_search"), repeats)
    report["pouring"] = results
    print_table("pouring: 16 examples, 64 containers, k = 8, planar + height range", results)

    r = report["reaching"]
    lm, nm, rbf = r["lm"], r["nelder_mead"], r["rbf"]
    bars = {
        "median_error_le_1mm": lm["median_mm"] <= 1.0,
        "under_1cm_ge_90pct": lm["under_1cm"] >= 0.9,
        "mean_10x_lower_than_rbf": rbf["mean_mm"] >= 10.0 * lm["mean_mm"],
        "median_solve_le_0.5ms": lm["solve_ms_median"] <= 0.5,
        "p95_solve_le_1.5ms": lm["solve_ms_p95"] <= 1.5,
        "20x_faster_than_nelder_mead_at_equal_or_lower_error": (
            nm["solve_ms_median"] >= 20.0 * lm["solve_ms_median"] and lm["mean_mm"] <= nm["mean_mm"]),
        "batch_114_le_30ms": lm["batch_ms"] <= 30.0,
        "default_beats_every_other_optimizer": all(
            lm["mean_mm"] <= r[m]["mean_mm"] and lm["solve_ms_median"] <= r[m]["solve_ms_median"]
            for m in r if m not in ("lm", "rbf")),
    }
    report["bars"] = bars
    report["total_s"] = time.perf_counter() - t_start
    (OUT / "solver.json").write_text(json.dumps(report, indent=2))
    print("\nbars (reaching, LM):")
    for name, ok in bars.items():
        print(f"  {'met ' if ok else 'MISS'}  {name}")
    print(f"\nspeed-up over Nelder-Mead: {nm['solve_ms_median'] / lm['solve_ms_median']:.0f}x; "
          f"total {report['total_s']:.1f} s; wrote {OUT / 'solver.json'} and {OUT / 'solver_error_maps.png'}")
    return report


if __name__ == "__main__":
    main()
