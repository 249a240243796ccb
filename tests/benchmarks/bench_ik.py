"""Arm IK benchmark: the live per-frame cost of both arms, and the batch path for clips.

Run `python tests/benchmarks/bench_ik.py`. On the sample humanoid it streams wrist targets
(smooth paths in front of and across the body, turning hands, a slowly leaning spine) and
times, per frame: both arms with `solve_arm` (the live path), the same when the targets sit
across the chest so the torso search runs, and the calibrated mapping around them
(`map_frame` + root channels + `distribute_spine` + both arms). Then `solve_arm_batch` on one 90-frame clip
and on 1000 frames. Prints a table and writes out/bench/ik.json. Timings are reported,
never asserted (DESIGN.md §5: the live mapping's bar is 0.5 ms per frame in total).
"""

import json
import math
import pathlib
import platform
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from demoblend_addon import humanoid  # noqa: E402
from solver import quat, skeleton_from_bone_table  # noqa: E402
from solver.calibration import calibrate, local_channels, map_frame, tracked_bones  # noqa: E402
from solver.ik import ArmChain, solve_arm_batch  # noqa: E402
from solver.ik_scalar import solve_arm  # noqa: E402
from solver.spine import SpineChain, distribute_spine  # noqa: E402

OUT = ROOT / "out" / "bench"
FRAMES = 2000
REPEATS_BATCH = 15


def _stream(skeleton, n, across=False):
    """Per-frame poses (spine lean) and both arms' wrist and hand targets."""
    s = np.linspace(0.0, 1.0, n)
    pose = np.tile(skeleton.rest_pose(), (n, 1, 1))
    lean = quat.from_axis_angle([1.0, 0.0, 0.0], 0.25 * np.sin(2 * math.pi * s))
    twist = quat.from_axis_angle([0.0, 0.0, 1.0], 0.3 * np.sin(3 * math.pi * s))
    for name in ("spine_01", "spine_02", "spine_03"):
        pose[:, skeleton.index(name)] = quat.power(quat.multiply(lean, twist), 1.0 / 3.0)
    targets = {}
    for side, sign in (("L", 1.0), ("R", -1.0)):
        angle = 2 * math.pi * (s + (0.0 if side == "L" else 0.37))
        if across:
            x = sign * (-0.12 + 0.1 * np.cos(angle))
            y = -0.22 - 0.05 * np.sin(angle)
            z = 1.3 + 0.1 * np.sin(2 * angle)
        else:
            x = sign * (0.25 + 0.15 * np.cos(angle))
            y = -0.3 - 0.1 * np.sin(angle)
            z = 1.2 + 0.15 * np.sin(2 * angle)
        hand = quat.from_axis_angle([0.3, 0.2 * sign, 1.0], 1.5 * np.sin(angle))
        targets[side] = (np.column_stack((x, y, z)), hand)
    return pose, targets


def _stats_us(samples_ns):
    a = np.asarray(samples_ns, dtype=float) / 1000.0
    return {"median_us": float(np.median(a)), "p95_us": float(np.percentile(a, 95)),
            "mean_us": float(a.mean()), "max_us": float(a.max())}


def bench_live(chains, skeleton, across):
    pose, targets = _stream(skeleton, FRAMES, across=across)
    times = []
    swivel_moved = 0
    for i in range(FRAMES):
        frame_pose = pose[i]
        t0 = time.perf_counter_ns()
        solutions = []
        for side, chain in chains.items():
            wrist, hand = targets[side]
            solutions.append(solve_arm(chain, frame_pose, wrist[i], hand[i]))
            solutions[-1].write(frame_pose)
        times.append(time.perf_counter_ns() - t0)
        swivel_moved += any(sol.swivel_angle > chain.default_swivel for sol in solutions)
    return _stats_us(times[50:]), swivel_moved / FRAMES


def bench_mapping(chains, skeleton):
    """map_frame + spine distribution + both arms per frame, from synthetic tracker samples."""
    bones = tracked_bones(humanoid.BONE_MAP)
    rest_pos, rest_rot = skeleton.fk(skeleton.rest_pose())
    tpose = {part: (rest_pos[skeleton.index(b)], rest_rot[skeleton.index(b)]) for part, b in bones.items()}
    calibration = calibrate(skeleton, bones, tpose)
    spine = SpineChain.from_bone_map(skeleton, humanoid.BONE_MAP)
    pose, targets = _stream(skeleton, FRAMES)
    _, rot = skeleton.fk(pose)
    head = rot[:, skeleton.index("head")]
    frames = []
    for i in range(FRAMES):
        frames.append({
            "spine": (rest_pos[skeleton.index("hips")], rest_rot[skeleton.index("hips")]),
            "head": (rest_pos[skeleton.index("head")], head[i]),
            "hand.L": (targets["L"][0][i], targets["L"][1][i]),
            "hand.R": (targets["R"][0][i], targets["R"][1][i]),
        })
    current = skeleton.rest_pose()
    translations = np.zeros((skeleton.n_joints, 3))
    root = skeleton.index(bones["spine"])
    times = []
    for i in range(FRAMES):
        t0 = time.perf_counter_ns()
        mapped = map_frame(calibration, frames[i])
        translations[root], current[root] = local_channels(skeleton, root, mapped.root_position, mapped.root_rotation)
        current = distribute_spine(spine, current, mapped.rotations["head"])
        for side, chain in chains.items():
            part = f"hand.{side}"
            solve_arm(chain, current, mapped.positions[part], mapped.rotations[part], translations).write(current)
        times.append(time.perf_counter_ns() - t0)
    return _stats_us(times[50:])


def bench_batch(chain, skeleton, n):
    pose, targets = _stream(skeleton, n)
    wrist, hand = targets[chain.side]
    solve_arm_batch(chain, pose, wrist, hand)  # warm up
    times = []
    for _ in range(REPEATS_BATCH):
        t0 = time.perf_counter_ns()
        solve_arm_batch(chain, pose, wrist, hand)
        times.append(time.perf_counter_ns() - t0)
    a = np.asarray(times, dtype=float) / 1e6
    return {"frames": n, "call_ms_median": float(np.median(a)), "call_ms_p95": float(np.percentile(a, 95)),
            "per_frame_us": float(np.median(a) * 1000.0 / n)}


def main():
    skeleton = skeleton_from_bone_table(*humanoid.bone_table())
    chains = {side: ArmChain.from_bone_map(skeleton, humanoid.BONE_MAP, side) for side in ("L", "R")}
    results = {"machine": platform.platform(), "python": platform.python_version(),
               "numpy": np.__version__, "frames": FRAMES}
    live, moved = bench_live(chains, skeleton, across=False)
    results["live_both_arms"] = {**live, "torso_search_share": moved}
    live_across, moved_across = bench_live(chains, skeleton, across=True)
    results["live_both_arms_across_body"] = {**live_across, "torso_search_share": moved_across}
    results["live_mapping_frame"] = bench_mapping(chains, skeleton)
    results["batch_clip_90"] = bench_batch(chains["R"], skeleton, 90)
    results["batch_1000"] = bench_batch(chains["R"], skeleton, 1000)

    rows = [
        ("live: both arms, solve_arm x2", results["live_both_arms"]),
        ("live: both arms, across the chest (torso search)", results["live_both_arms_across_body"]),
        ("live: map_frame + root + spine + both arms", results["live_mapping_frame"]),
    ]
    print(f"{'case':<52} {'median us':>10} {'p95 us':>10} {'max us':>10}")
    for label, r in rows:
        print(f"{label:<52} {r['median_us']:>10.1f} {r['p95_us']:>10.1f} {r['max_us']:>10.1f}")
    print(f"frames where an elbow swung out of the torso: {100 * moved:.0f}% (front), "
          f"{100 * moved_across:.0f}% (across the chest)")
    print()
    print(f"{'batch (one arm)':<52} {'call ms':>10} {'p95 ms':>10} {'us/frame':>10}")
    for key in ("batch_clip_90", "batch_1000"):
        r = results[key]
        print(f"{'solve_arm_batch, ' + str(r['frames']) + ' frames':<52} {r['call_ms_median']:>10.2f} "
              f"{r['call_ms_p95']:>10.2f} {r['per_frame_us']:>10.2f}")
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / "ik.json"
    path.write_text(json.dumps(results, indent=2))
    print(f"\nwrote {path.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
