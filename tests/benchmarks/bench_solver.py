"""Inverse-blending benchmark: the paper's reaching evaluation (§5, Fig. 5), extrapolation,
and a comparison of the optimizers in which each is at its best.

Run `python tests/benchmarks/bench_solver.py`. Builds, reproducibly, a reaching cluster of
16 example motions on the sample humanoid: minimum-jerk wrist paths toward 16 goals spread
over the reachable front volume of the right arm (a jittered 4 x 4 azimuth / elevation
layout around the shoulder, near and far reach distances alternating like a checkerboard,
placed without reference to the goal sphere), solved per frame with the analytic arm IK,
with per-example swivel, timing and spine lean. Then:

* 114 goals spread evenly over a spherical cap of radius 0.8 m in front of the character
  (the sphere's centre behind the shoulder, so the cap is within reach; the cap is the
  largest one around the examples' mean direction that fits in their angular coverage, so
  its rim runs along the coverage's edge, as in Fig. 5) are solved with RBF interpolation
  alone and with inverse blending under each optimizer (k = 8, 3-DOF position at the final
  frame), at the default tolerance (0.1 mm, what a user gets) and at a strict one (1e-6 m,
  so that no method is stopped by the shared tolerance: the comparisons use this run).
  Reported over all goals and separately for the inner goals and the cap's outer band.
* Extrapolation: 114 goals over the whole part of the same sphere within the arm's reach,
  most of them outside the examples' coverage; for those the number is the closest reach,
  and how far each method stays above the best reach any method found.
* Tuning first, at the strict tolerance: the SmartBody coordinate search over its step and
  sweep cap (within Nelder-Mead's evaluation budget), Nelder-Mead over its tolerances, RBF
  alone over its kernel width; the comparisons run each at its best setting (stated in the
  JSON next to every result).
* A pointing cluster (2-DOF pointing constraint) and a pouring cluster (planar + height
  range), at the default tolerance.

Prints the tables and, through `bars`, every number the README quotes beside its bar;
writes out/bench/solver.json and the two Fig. 5-style error maps to
out/bench/solver_error_maps.png. Timings are reported, never asserted.
"""

import json
import math
import pathlib
import sys
import time
from dataclasses import dataclass

ROOT = pathlib.Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

import solver  # noqa: E402
from bars import at_least, at_most  # noqa: E402
from demoblend_addon import humanoid  # noqa: E402
from solver import quat  # noqa: E402
from solver.ik import ArmChain, solve_arm_batch  # noqa: E402
from solver.rbf import default_sigma  # noqa: E402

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
DEFAULT_TOLERANCE = 1e-4  # InverseBlender's default (m / rad): where a solve stops for a user
STRICT_TOLERANCE = 1e-6  # far below every method's own stopping rule: the comparison's tolerance
STRICT_REACHED_PCT = 95.0  # bar: LM meets the strict tolerance on this share of the cap's goals
# The per-target baselines' evaluation budget: Nelder-Mead's own default, 400 blended poses
# per weight; the coordinate search gets the same (a sweep tries at most 2k moves).
EVALUATION_BUDGET = 400 * K
CS_STEPS = (0.01, 0.005, 0.002, 0.001, 0.0005)
CS_SWEEPS = (80, EVALUATION_BUDGET // (2 * K))  # SmartBody's 80, and the evaluation budget
# Nelder-Mead's stopping rule besides the tolerance: stalled over a window of this many
# (k + 1) evaluations (see solver.optimize.SEARCH_STALL); None: never, run to the budget.
NM_STALL_WINDOWS = (5, 10, 20, 40, None)
SIGMA_FACTORS = (0.5, 0.75, 0.85, 1.0, 1.15, 1.3, 1.5, 2.0, 3.0)  # x the automatic sigma's median
TUNING_STRIDE = 6  # the coordinate search is tuned on every 6th cap goal (19), Nelder-Mead on every 12th
NM_OUTSIDE_GOALS = 6  # ... and on this many goals outside the coverage, where its tolerances matter
# Outside the coverage the per-target baselines run to their evaluation caps (up to a second
# a goal): in the extrapolation run these solve every third goal, the others all of them.
SAMPLED_IN_EXTRAPOLATION = ("nelder_mead", "coordinate_search")
EXTRAPOLATION_SAMPLE_STRIDE = 3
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
    return solver.MotionClip(sk, rotations, root, FPS, n, None, name, frame_start=1)  # last frame, 1-based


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
# Methods and their settings
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Entry:
    """One row of a comparison: a method (the JSON key), the blender it solves with, the
    `method=` passed to it with its `method_options`, and its settings as stated in the JSON."""

    key: str
    blender: object
    method: str
    settings: dict
    options: dict = None


def entries_for(blender, tuned, keys=ALL_METHODS, rbf_blender=None):
    """The comparison rows solving with `blender`: RBF alone (with `rbf_blender`'s sigma
    when given), LM and the hill climbing / gradient descent at their defaults, Nelder-Mead
    and the coordinate search with their tuned options (`tuned`: {method: options})."""
    rows = []
    for key in keys:
        if key == "rbf":
            rbf = blender if rbf_blender is None else rbf_blender
            rows.append(Entry(key, rbf, "rbf", {"sigma": "automatic" if rbf.sigma is None else rbf.sigma}))
        else:
            options = tuned.get(key, {})
            rows.append(Entry(key, blender, key, dict(options), dict(options)))
    return rows


# ---------------------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------------------


def solve_each(blender, targets, method=None, warm_starts=False, options=None):
    """Every target solved once on its own (warm_starts: each from the previous result, as
    when following a moving target): per-target errors (m or rad), iterations, evaluations,
    reached flags and solve times (s)."""
    out = {f: [] for f in ("errors", "iterations", "evaluations", "reached", "times")}
    res = None
    for target in targets:
        res = blender.solve(target, method=method, warm_start=res if warm_starts else None,
                            method_options=options)
        out["errors"].append(res.error)
        out["iterations"].append(res.iterations)
        out["evaluations"].append(res.evaluations)
        out["reached"].append(res.reached)
        out["times"].append(res.time_s)
    return {f: np.array(v) for f, v in out.items()}


def summarise(run, mask=None, unit="mm", batch_s=None):
    """Statistics of one method's `solve_each` run (restricted to `mask`): errors in mm (or
    mrad), the shares under 1 and 10 of them, the share that met the tolerance, iterations,
    evaluations, and times in ms (every solve of every repeat; batch: median of repeats)."""
    sel = slice(None) if mask is None else mask
    e = run["errors"][sel] * 1e3
    t = run["times"][..., sel].ravel() * 1e3
    small = "under_1mm" if unit == "mm" else "under_1mrad"
    large = "under_1cm" if unit == "mm" else "under_10mrad"
    return {
        "goals": int(e.size),
        f"mean_{unit}": float(np.mean(e)), f"median_{unit}": float(np.median(e)),
        f"p95_{unit}": float(np.percentile(e, 95)), f"max_{unit}": float(np.max(e)),
        small: float(np.mean(e < 1.0)), large: float(np.mean(e < 10.0)),
        "reached": float(np.mean(run["reached"][sel])),
        "iterations_median": float(np.median(run["iterations"][sel])),
        "iterations_p95": float(np.percentile(run["iterations"][sel], 95)),
        "evaluations_median": float(np.median(run["evaluations"][sel])),
        "solve_ms_median": float(np.median(t)), "solve_ms_p95": float(np.percentile(t, 95)),
        "batch_ms": None if batch_s is None else float(batch_s * 1e3),
    }


def run_case(entries, targets, repeats, unit="mm", subsets=None):
    """Every entry solves every target one by one; RBF and LM (the fast, vectorised ones)
    `repeats` times and as whole batches too, the per-target baselines once (their batch is
    the same loop). Returns ({key: summary}, {subset: {key: summary}}, {key: per-target run}).
    subsets: {name: boolean mask over targets} summarised separately (same runs)."""
    results, per_target = {}, {}
    subset_results = {name: {} for name in (subsets or {})}
    for entry in entries:
        blender = entry.blender
        vectorised = entry.key in ("rbf", "lm")
        blender.solve(targets[0], method=entry.method, method_options=entry.options)  # warm-up
        runs = [solve_each(blender, targets, entry.method, options=entry.options)
                for _ in range(repeats if vectorised else 1)]
        run = dict(runs[-1])
        run["times"] = np.stack([r["times"] for r in runs])
        batch_s = None
        if vectorised:
            batch_times = []
            for _ in range(repeats):
                batch = blender.solve_batch(targets, method=entry.method, method_options=entry.options)
                batch_times.append(batch.time_s)
            batch_s = float(np.median(batch_times))
        results[entry.key] = summarise(run, unit=unit, batch_s=batch_s)
        results[entry.key]["settings"] = {"method": entry.method, **entry.settings}
        if vectorised:
            results[entry.key][f"batch_max_diff_{unit}"] = float(
                np.max(np.abs(np.max(batch.errors, axis=1) - run["errors"])) * 1e3)
        per_target[entry.key] = run
        for name, mask in (subsets or {}).items():
            if np.any(mask):
                # batch_ms stays the whole batch's: a batch is not split by region
                subset_results[name][entry.key] = summarise(run, mask, unit, batch_s)
    return results, subset_results, per_target


# ---------------------------------------------------------------------------------------
# Tuning the baselines
# ---------------------------------------------------------------------------------------


def _better(a, b):
    """Is summary a better than b: a lower mean error, or one within the strict tolerance
    of b's (a tie) with fewer evaluations."""
    if abs(a["mean_mm"] - b["mean_mm"]) <= STRICT_TOLERANCE * 1e3:
        return a["evaluations_median"] < b["evaluations_median"]
    return a["mean_mm"] < b["mean_mm"]


def tune_coordinate_search(blender, goals):
    """SmartBody's coordinate search over steps x sweep caps, at the strict tolerance.

    The sweep caps are SmartBody's 80 and the evaluation budget Nelder-Mead gets (a sweep
    tries at most 2k moves), so the best setting is the best within that budget: the error
    of a fixed-step search falls with the step until the sweeps run out."""
    curve, best = [], None
    for delta in CS_STEPS:
        previous = None
        for sweeps in CS_SWEEPS:
            if previous is not None and previous["iterations_max"] < CS_SWEEPS[0]:
                point = dict(previous, max_sweeps=sweeps)  # the cap never bound: same run
            else:
                run = solve_each(blender, goals, "coordinate_search",
                                 options={"delta": delta, "max_sweeps": sweeps})
                point = summarise(run)
                point.update(delta=delta, max_sweeps=sweeps, iterations_max=int(np.max(run["iterations"])))
            curve.append(point)
            previous = point
            if best is None or _better(point, best):
                best = point
    return {"goals": len(goals), "tolerance_m": blender.tolerance, "curve": curve,
            "best": {"delta": best["delta"], "max_sweeps": best["max_sweeps"]}}


def tune_nelder_mead(blender, goals):
    """scipy Nelder-Mead over its stall window (its stopping rule short of the tolerance)
    at its evaluation budget, strict tolerance."""
    grid, best = [], None
    for window in NM_STALL_WINDOWS:
        run = solve_each(blender, goals, "nelder_mead",
                         options={"stall_window": window, "max_evaluations": EVALUATION_BUDGET})
        point = summarise(run)
        point.update(stall_window=window)
        grid.append(point)
        if best is None or _better(point, best):
            best = point
    return {"goals": len(goals), "tolerance_m": blender.tolerance, "max_evaluations": EVALUATION_BUDGET,
            "grid": grid, "best": {"stall_window": best["stall_window"]}}


def tune_rbf_sigma(cluster, constraint, goals):
    """RBF alone over kernel widths: multiples of the automatic sigma's median over the
    goals (the mean nearest-neighbour spacing of the k examples chosen), and the automatic
    per-target sigma itself. Returns the tuning record and the best blender."""
    auto = solver.InverseBlender(cluster, constraint, k=K)
    indices, _ = auto.nearest(auto.constraints.pack_targets(goals))
    reference = float(np.median(default_sigma(auto.example_features[indices])))
    curve = []
    best, best_blender = None, None
    for factor in (None,) + SIGMA_FACTORS:
        blender = auto if factor is None else solver.InverseBlender(cluster, constraint, k=K, sigma=reference * factor)
        point = summarise(solve_each(blender, goals, "rbf"))
        point.update(sigma=None if factor is None else reference * factor, sigma_factor=factor)
        curve.append(point)
        if best is None or _better(point, best):
            best, best_blender = point, blender
    return {"goals": len(goals), "reference_sigma": reference,
            "note": "sigma in normalised feature units; None = automatic per target",
            "curve": curve, "best": {"sigma": best["sigma"], "sigma_factor": best["sigma_factor"]}}, best_blender


# ---------------------------------------------------------------------------------------
# Extrapolation: the sphere's whole reachable part
# ---------------------------------------------------------------------------------------


class ReachableSphere:
    """N_GOALS goals spread evenly over the whole part of the 0.8 m sphere within the arm's
    reach (distance from the shoulder <= upper arm + forearm), i.e. the paper's "spherical
    surface within reach of the character" without fitting it to the examples. `inside`:
    the goals in the convex hull of the examples' wrist ends (a blend can get there);
    the others lie outside the examples' coverage, where the best any blend can do is the
    closest reach."""

    def __init__(self, rig, example_ends, n=N_GOALS):
        from scipy.spatial import Delaunay

        self.centre = sphere_centre(rig)
        offset = rig.shoulder - self.centre
        h = float(np.linalg.norm(offset))
        self.arm_length = float(rig.arm.upper_length + rig.arm.lower_length)
        r = SPHERE_RADIUS
        # |c + r u - s| <= L  <=>  the angle between u and (s - c) is at most this:
        self.half_angle = math.acos((r * r + h * h - self.arm_length ** 2) / (2.0 * r * h))
        self.goals = self.centre + r * cap_directions(n, self.half_angle, offset / h).T
        self.inside = Delaunay(example_ends).find_simplex(self.goals) >= 0
        self.distance_to_examples = np.min(
            np.linalg.norm(self.goals[:, None] - example_ends[None], axis=-1), axis=1)


def extrapolate(entries, sphere):
    """`run_case` over the sphere's goals, split inside / outside the examples' hull; the
    SAMPLED_IN_EXTRAPOLATION methods on every EXTRAPOLATION_SAMPLE_STRIDE-th goal only.
    Returns the results, the split results (each method over the goals it solved), each
    method's run on the sampled goals (which every method solved) and those goals' indices."""
    sampled = np.arange(0, len(sphere.goals), EXTRAPOLATION_SAMPLE_STRIDE)
    results, parts, per_goal = {}, {"inside": {}, "outside": {}}, {}
    for entry in entries:
        rows = sampled if entry.key in SAMPLED_IN_EXTRAPOLATION else np.arange(len(sphere.goals))
        inside = sphere.inside[rows]
        r, p, run = run_case([entry], sphere.goals[rows], 1, subsets={"inside": inside, "outside": ~inside})
        results.update(r)
        for name in parts:
            parts[name].update(p[name])
        per_goal[entry.key] = {f: v[..., np.searchsorted(rows, sampled)] for f, v in run[entry.key].items()}
    return results, parts, per_goal, sampled


def excess_over_best(per_target, mask):
    """Per method: how far its error lies above the best any method found, per goal (mm)."""
    keys = list(per_target)
    errors = np.stack([per_target[k]["errors"][mask] for k in keys]) * 1e3
    best = errors.min(axis=0)
    out = {}
    for key, e in zip(keys, errors):
        x = e - best
        out[key] = {"error_median_mm": float(np.median(e)),
                    "median_mm": float(np.median(x)), "p95_mm": float(np.percentile(x, 95)),
                    "max_mm": float(np.max(x)), "within_0.1mm": float(np.mean(x <= 0.1))}
    return out, best


# ---------------------------------------------------------------------------------------
# Reporting
# ---------------------------------------------------------------------------------------


def print_table(case, results, unit="mm"):
    print(f"\n== {case} ==")
    small, large = ("under_1mm", "under_1cm") if unit == "mm" else ("under_1mrad", "under_10mrad")
    head = (f"{'method':36s} {'goals':>5s} {'mean':>8s} {'median':>9s} {'p95':>8s} {'max':>8s} {'<1' + unit[:2]:>6s} "
            f"{'<10' + unit[:2]:>6s} {'reach':>6s} {'ms med':>8s} {'ms p95':>8s} {'iter':>5s} {'batch ms':>9s}")
    print(head)
    print("-" * len(head))
    for method, r in results.items():
        batch = "-" if r["batch_ms"] is None else f"{r['batch_ms']:.2f}"
        print(f"{LABELS[method]:36s} {r['goals']:5d} {r['mean_' + unit]:8.3f} {r['median_' + unit]:9.5f} "
              f"{r['p95_' + unit]:8.4f} {r['max_' + unit]:8.2f} {100 * r[small]:5.1f}% {100 * r[large]:5.1f}% "
              f"{100 * r['reached']:5.1f}% {r['solve_ms_median']:8.3f} {r['solve_ms_p95']:8.3f} "
              f"{r['iterations_median']:5.0f} {batch:>9s}")
    print(f"(errors in {unit}; reach: share within the tolerance; times per solve in ms; batch: all goals at once, "
          "only for the vectorised methods)")


def print_tuning(tuning):
    cs = tuning["coordinate_search"]
    print(f"\n== tuning on {cs['goals']} of the cap's goals, strict tolerance ==")
    print("SmartBody coordinate search: step, sweep cap -> mean / median / p95 mm, evaluations, ms")
    for p in cs["curve"]:
        print(f"  delta {p['delta']:<7g} sweeps {p['max_sweeps']:>4d}: {p['mean_mm']:8.4f} {p['median_mm']:8.4f} "
              f"{p['p95_mm']:8.4f}  {p['evaluations_median']:6.0f} evals  {p['solve_ms_median']:7.2f} ms")
    print(f"  best: delta {cs['best']['delta']:g}, {cs['best']['max_sweeps']} sweeps")
    nm = tuning["nelder_mead"]
    print(f"scipy Nelder-Mead ({nm['goals']} goals, cap and outside the coverage, budget {nm['max_evaluations']} "
          "evaluations): stall window -> mean / median mm, evaluations, ms")
    for p in nm["grid"]:
        print(f"  stall window {str(p['stall_window']):>4s}: {p['mean_mm']:8.4f} {p['median_mm']:8.4f}  "
              f"{p['evaluations_median']:6.0f} evals  {p['solve_ms_median']:7.2f} ms")
    print(f"  best: stall window {nm['best']['stall_window']}")
    rb = tuning["rbf_sigma"]
    print(f"RBF alone: sigma (x the automatic sigma's median {rb['reference_sigma']:.3f}) -> mean / median mm")
    for p in rb["curve"]:
        label = "automatic" if p["sigma_factor"] is None else f"x{p['sigma_factor']:g}"
        print(f"  {label:>9s}: {p['mean_mm']:8.3f} {p['median_mm']:8.3f}")
    best = rb["best"]["sigma_factor"]
    print(f"  best: {'automatic' if best is None else f'x{best:g}'}")


def print_excess(excess, outside_n):
    print(f"\nclosest reach outside the coverage, on the {outside_n} goals every method solved: error above the best "
          "any method found (mm)")
    for key, x in excess.items():
        print(f"  {LABELS[key]:36s} median {x['median_mm']:9.5f}  p95 {x['p95_mm']:8.4f}  max {x['max_mm']:8.3f}  "
              f"within 0.1 mm {100 * x['within_0.1mm']:5.1f}%")


def follow_path(blender, cap, n=120):
    """Interactive re-solving: a target gliding over the cap, each solve warm-started."""
    t = np.linspace(0.0, 1.0, n)
    angle = cap.half_angle * 0.8
    local = np.stack((np.sin(angle * np.sin(2 * np.pi * t)), np.sin(angle * np.sin(4 * np.pi * t) * 0.6),
                      np.ones(n)), axis=-1)
    local /= np.linalg.norm(local, axis=-1, keepdims=True)
    targets = cap.centre + SPHERE_RADIUS * (local @ cap.frame.T)
    run = solve_each(blender, targets, warm_starts=True)
    out = summarise(run, batch_s=float(np.sum(run["times"])))
    out["total_ms"] = out.pop("batch_ms")
    out["frames"] = n
    return out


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


def solver_bars(report):
    """The bars (DESIGN.md §5 and issue 13) beside every number the README quotes.

    Precision and speed of the product are read at the default tolerance (what a user
    gets); every comparison between methods at the strict one, where no method is stopped
    by the shared tolerance."""
    d, s = report["reaching"], report["reaching_strict"]
    lm, lm_s = d["lm"], s["lm"]
    others = [m for m in s if m not in ("lm", "rbf")]
    nm_s, cs_s, rbf_s = s["nelder_mead"], s["coordinate_search"], s["rbf"]
    inside = report["extrapolation_inside"]["lm"]
    excess = report["extrapolation_excess_over_best"]["lm"]
    best_outside = report["extrapolation_setup"]["outside_best_reach_mm_median"]
    rows = {}
    print("\nbars: measured value beside its bar (DESIGN.md §5; the comparisons at the strict tolerance)")
    print(" default tolerance (0.1 mm), reaching cap, 114 goals, LM:")
    rows["default_lm_median_error_mm"] = at_most("median error", lm["median_mm"], 1.0, "mm")
    rows["default_lm_under_1cm_pct"] = at_least("goals under 1 cm", 100.0 * lm["under_1cm"], 90.0, "%")
    rows["default_lm_solve_ms_median"] = at_most("median solve", lm["solve_ms_median"], 0.5, "ms")
    rows["default_lm_solve_ms_p95"] = at_most("p95 solve", lm["solve_ms_p95"], 1.5, "ms")
    rows["default_lm_batch_114_ms"] = at_most("batch of 114", lm["batch_ms"], 30.0, "ms")
    print(f" strict tolerance ({STRICT_TOLERANCE:g} m), reaching cap, 114 goals:")
    rows["strict_lm_median_error_mm"] = at_most("LM median error", lm_s["median_mm"], STRICT_TOLERANCE * 1e3, "mm")
    rows["strict_lm_reached_pct"] = at_least("LM goals within the strict tolerance", 100.0 * lm_s["reached"],
                                             STRICT_REACHED_PCT, "%")
    rows["strict_lm_mean_error_mm"] = at_most("LM mean error (<= every other optimizer's)", lm_s["mean_mm"],
                                              min(s[m]["mean_mm"] for m in others), "mm")
    rows["strict_lm_solve_ms_median"] = at_most("LM median solve (<= every other optimizer's)", lm_s["solve_ms_median"],
                                                min(s[m]["solve_ms_median"] for m in others), "ms")
    rows["strict_rbf_mean_error_mm"] = at_least("RBF alone (best sigma) mean error (>= 10x LM's)", rbf_s["mean_mm"],
                                                10.0 * lm_s["mean_mm"], "mm")
    rows["strict_nelder_mead_solve_ms_median"] = at_least(
        "tuned Nelder-Mead median solve (>= 20x LM's)", nm_s["solve_ms_median"], 20.0 * lm_s["solve_ms_median"], "ms")
    rows["strict_nelder_mead_mean_error_mm"] = at_least(
        "tuned Nelder-Mead mean error (>= LM's)", nm_s["mean_mm"], lm_s["mean_mm"], "mm")
    rows["strict_coordinate_search_median_error_mm"] = at_least(
        "tuned coordinate search median error (>= LM's)", cs_s["median_mm"], lm_s["median_mm"], "mm")
    cs_tuning = report["tuning"]["coordinate_search"]
    smartbody = next(p for p in cs_tuning["curve"] if p["delta"] == CS_STEPS[0])
    tuned_point = next(p for p in cs_tuning["curve"] if p["delta"] == cs_tuning["best"]["delta"]
                       and p["max_sweeps"] == cs_tuning["best"]["max_sweeps"])
    rows["tuning_coordinate_search_step_0.01_median_error_mm"] = at_least(
        f"coordinate search at step {CS_STEPS[0]:g}, tuning goals' median (>= best's)", smartbody["median_mm"],
        tuned_point["median_mm"], "mm")
    rows["strict_coordinate_search_solve_ms_median"] = at_least(
        "tuned coordinate search median solve (>= LM's)", cs_s["solve_ms_median"], lm_s["solve_ms_median"], "ms")
    setup = report["extrapolation_setup"]
    print(f" extrapolation, the sphere's reachable part, strict tolerance: {setup['goals_inside']} goals in the "
          f"examples' hull, {setup['goals_outside']} outside (closest reach: on the {setup['excess_goals_outside']} "
          "every method solved):")
    rows["extrapolation_inside_lm_median_error_mm"] = at_most("inside: LM median error", inside["median_mm"], 1.0, "mm")
    rows["extrapolation_outside_lm_median_error_mm"] = at_most(
        "outside: LM closest reach, median (<= the best reach's + 0.1)", excess["error_median_mm"], best_outside + 0.1,
        "mm")
    rows["extrapolation_outside_lm_excess_p95_mm"] = at_most(
        "outside: LM above the best reach found, p95", excess["p95_mm"], 0.1, "mm")
    rows["extrapolation_outside_lm_within_0.1mm_pct"] = at_least(
        "outside: LM within 0.1 mm of the best reach found", 100.0 * excess["within_0.1mm"], 95.0, "%")
    return rows


def main(repeats=3):
    t_start, cpu_start = time.perf_counter(), time.process_time()
    OUT.mkdir(parents=True, exist_ok=True)
    rig = Rig()
    report = {
        "machine": {"note": "2-core machine, shared; timings are noisy"},
        "tolerances": {"default_m_or_rad": DEFAULT_TOLERANCE, "strict_m_or_rad": STRICT_TOLERANCE},
        "units": {
            "reaching": "errors in mm (wrist distance to the goal at the final frame), over all 114 goals of the "
                        "cap inside the examples' coverage, at the default tolerance; reaching_strict: the same "
                        "at the strict tolerance; *_inside / *_border: the cap's inner goals / its outer band",
            "extrapolation": "114 goals over the sphere's whole part within the arm's reach, strict tolerance; "
                             "*_inside: in the examples' hull, *_outside: the others (closest reach), each method "
                             "over the goals it solved (see extrapolation_setup.sampled_methods); *_common_*: every "
                             "method over the sampled goals all of them solved; extrapolation_excess_over_best: "
                             "on those, per goal, a method's error minus the best any method found",
            "pointing": "errors in milliradians (chordal pointing angle): *_mrad keys",
            "pouring": "errors in mm (largest of planar distance and height-range violation)",
            "timing": "solve_ms_*: over every single solve of every repeat; batch_ms: median of the repeats "
                      f"({repeats} for RBF and LM; the per-target baselines run once and have no batch)",
            "reached": "share of goals whose error met the run's tolerance",
        },
    }

    t0 = time.perf_counter()
    clips = reaching_cluster(rig)
    build_s = time.perf_counter() - t0
    cluster = solver.Cluster(clips, "reach")
    constraint = solver.PositionConstraint("hand.R")
    t0 = time.perf_counter()
    reach = solver.InverseBlender(cluster, constraint, k=K, tolerance=DEFAULT_TOLERANCE)
    prepare_s = time.perf_counter() - t0
    strict = solver.InverseBlender(cluster, constraint, k=K, tolerance=STRICT_TOLERANCE)
    ends = reach.example_world["hand.R"][:, 0, :]
    cap = GoalCap(rig, ends)
    goals = cap.goals
    sphere = ReachableSphere(rig, ends)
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
          f"{int((~cap.inside).sum())} in its outer band (border), {int(cap.in_hull.sum())} in the examples' hull; "
          f"goals {reach_from_shoulder.min():.2f}-{reach_from_shoulder.max():.2f} m from the shoulder")

    # Each baseline at its best first, at the strict tolerance (see the tune_* docstrings).
    t0 = time.perf_counter()
    outside_goals = sphere.goals[~sphere.inside]
    tuning = {
        "coordinate_search": tune_coordinate_search(strict, goals[::TUNING_STRIDE]),
        "nelder_mead": tune_nelder_mead(strict, np.concatenate(
            (goals[::2 * TUNING_STRIDE], outside_goals[::len(outside_goals) // NM_OUTSIDE_GOALS][:NM_OUTSIDE_GOALS]))),
    }
    tuning["rbf_sigma"], rbf_blender = tune_rbf_sigma(cluster, constraint, goals)
    tuning["tuning_s"] = time.perf_counter() - t0
    report["tuning"] = tuning
    print_tuning(tuning)
    tuned = {"coordinate_search": tuning["coordinate_search"]["best"],
             "nelder_mead": dict(tuning["nelder_mead"]["best"], max_evaluations=EVALUATION_BUDGET)}

    regions = {"inside": cap.inside, "border": ~cap.inside}
    for suffix, blender in (("", reach), ("_strict", strict)):
        results, parts, per_goal = run_case(entries_for(blender, tuned, rbf_blender=rbf_blender), goals, repeats,
                                            subsets=regions)
        report["reaching" + suffix] = results
        report[f"reaching{suffix}_inside"] = parts["inside"]
        report[f"reaching{suffix}_border"] = parts["border"]
        label = f"tolerance {blender.tolerance:g} m"
        print_table(f"reaching, {label}: 16 examples, 114 goals on a 0.8 m sphere, k = 8, 3-DOF position", results)
        print_table(f"reaching, {label}: the {int(cap.inside.sum())} inner goals", parts["inside"])
        print_table(f"reaching, {label}: the {int((~cap.inside).sum())} goals in the cap's outer band", parts["border"])
        if not suffix:
            errors_at_default = per_goal
    reached = {"rbf": reached_positions(rbf_blender, goals, "rbf"), "lm": reached_positions(reach, goals, "lm")}
    draw_error_maps(cap, goals, reached, ends, errors_at_default["rbf"]["errors"], errors_at_default["lm"]["errors"],
                    OUT / "solver_error_maps.png")

    # Extrapolation: the whole reachable part of the sphere, the examples' coverage and beyond.
    results, parts, per_goal, sampled = extrapolate(entries_for(strict, tuned, rbf_blender=rbf_blender), sphere)
    excess, best = excess_over_best(per_goal, ~sphere.inside[sampled])
    common = {name: {key: summarise(run, mask) for key, run in per_goal.items()}
              for name, mask in (("inside", sphere.inside[sampled]), ("outside", ~sphere.inside[sampled]))}
    report["extrapolation_common_inside"], report["extrapolation_common_outside"] = common["inside"], common["outside"]
    report["extrapolation"] = results
    report["extrapolation_inside"] = parts["inside"]
    report["extrapolation_outside"] = parts["outside"]
    report["extrapolation_excess_over_best"] = excess
    distance = np.linalg.norm(sphere.goals - rig.shoulder, axis=1)
    report["extrapolation_setup"] = {
        "goals": len(sphere.goals), "goals_inside": int(sphere.inside.sum()),
        "goals_outside": int((~sphere.inside).sum()),
        "sampled_methods": list(SAMPLED_IN_EXTRAPOLATION), "sampled_every": EXTRAPOLATION_SAMPLE_STRIDE,
        "excess_goals_outside": int((~sphere.inside[sampled]).sum()),
        "half_angle_deg": math.degrees(sphere.half_angle), "arm_length_m": sphere.arm_length,
        "goal_distance_from_shoulder_m": [float(distance.min()), float(distance.max())],
        "outside_distance_to_nearest_example_end_mm": [
            float(np.min(sphere.distance_to_examples[~sphere.inside]) * 1e3),
            float(np.max(sphere.distance_to_examples[~sphere.inside]) * 1e3)],
        "outside_best_reach_mm_median": float(np.median(best))}
    print(f"\nextrapolation: 114 goals over the sphere's part within the arm's reach ({sphere.arm_length:.2f} m, "
          f"cap half angle {math.degrees(sphere.half_angle):.1f} deg), {int(sphere.inside.sum())} in the examples' "
          f"hull, {int((~sphere.inside).sum())} outside")
    print_table("extrapolation, strict tolerance: the goals in the examples' hull", parts["inside"])
    print_table("extrapolation, strict tolerance: the goals outside the coverage (closest reach)", parts["outside"])
    n_in, n_out = int(sphere.inside[sampled].sum()), int((~sphere.inside[sampled]).sum())
    print_table(f"extrapolation, the {len(sampled)} goals every method solved: the {n_in} in the hull",
                common["inside"])
    print_table(f"extrapolation, the {len(sampled)} goals every method solved: the {n_out} outside",
                common["outside"])
    print_excess(excess, int((~sphere.inside[sampled]).sum()))

    report["reaching_follow"] = follow_path(reach, cap)
    f = report["reaching_follow"]
    print(f"\nlive follow (warm starts along a 120-frame path over the cap): median "
          f"{f['solve_ms_median']:.3f} ms, p95 {f['solve_ms_p95']:.3f} ms, median iterations "
          f"{f['iterations_median']:.0f}, max error {f['max_mm']:.3f} mm")

    others = ("rbf", "lm", "nelder_mead")
    pointing = solver.InverseBlender(
        solver.Cluster(pointing_cluster(rig), "point"),
        solver.PointingConstraint("index_03.R", axis=(0.0, 1.0, 0.0)), k=K)
    report["pointing"], _, _ = run_case(entries_for(pointing, tuned, others), pointing_targets(rig), repeats,
                                        unit="mrad")
    print_table("pointing: 16 examples, 64 far targets, k = 8, 2-DOF pointing (errors: chordal mrad)",
                report["pointing"], unit="mrad")

    pouring = solver.InverseBlender(
        solver.Cluster(pouring_cluster(rig), "pour"),
        [solver.PlanarConstraint("hand.R"), solver.HeightRangeConstraint("hand.R", *POUR_RANGE)], k=K)
    tg = pouring_targets(rig)
    report["pouring"], _, _ = run_case(entries_for(pouring, tuned, others), np.concatenate((tg, tg), axis=1), repeats)
    print_table("pouring: 16 examples, 64 containers, k = 8, planar + height range", report["pouring"])

    report["bars"] = solver_bars(report)
    report["total_s"] = time.perf_counter() - t_start
    report["total_cpu_s"] = time.process_time() - cpu_start  # what it costs on one core, whatever else runs
    (OUT / "solver.json").write_text(json.dumps(report, indent=2))
    s = report["reaching_strict"]
    print(f"\nstrict tolerance: LM {s['nelder_mead']['solve_ms_median'] / s['lm']['solve_ms_median']:.0f}x faster than "
          f"the tuned Nelder-Mead; total {report['total_s']:.1f} s ({report['total_cpu_s']:.1f} s of CPU); wrote "
          f"{OUT / 'solver.json'} and {OUT / 'solver_error_maps.png'}")
    return report


if __name__ == "__main__":
    main()
