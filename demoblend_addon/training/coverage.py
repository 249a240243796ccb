"""Coverage maps (paper §5, Fig. 5): where a cluster reaches its targets and where it does not.

Targets spread evenly over a sphere -- the paper's 114 on a radius of 0.8 m; by default
the cap of it that faces the examples and just holds them, so the targets are "within
reach" and span what the cluster was shown -- or on a box grid are
solved twice, with RBF interpolation alone and with inverse blending (batched: one
vectorised solve per method). For each method a mesh is built whose vertices are where the
effector actually got to (as in Fig. 5) and whose point attributes `error_mm` (float) and
`error_color` (colour, blue = on target, red = `COLOR_FULL_MM` or worse) show the error;
faces come from the targets' own layout (the sphere's convex hull, the grid's lattice
edges). The statistics (mean, median, max, share under 1 cm) go to the Scene's training
settings, where the panel reads them, and every target to a CSV.

Errors are distances in millimetres: a position or planar miss, or, for a pointing
constraint, how far from the target the pointing ray passes.
"""

import csv
import math
import os
from dataclasses import dataclass

import numpy as np

import bmesh
import bpy

from .problem import TrainingError, bone_for_role, training_setup

#: error (mm) drawn full red
COLOR_FULL_MM = 20.0
COLLECTION_NAME = "DemoBlend Coverage"
METHODS = (("rbf", "RBF"), ("ib", "Inverse Blending"))


# -- target layouts ---------------------------------------------------------------------


def cap_directions(count, axis, half_angle):
    """`count` unit vectors spread evenly (equal area, golden-angle spiral) over a cap."""
    axis = np.asarray(axis, dtype=float)
    axis = axis / np.linalg.norm(axis)
    i = np.arange(count) + 0.5
    cos_t = 1.0 - (1.0 - math.cos(half_angle)) * i / count
    sin_t = np.sqrt(np.maximum(0.0, 1.0 - cos_t ** 2))
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    return cos_t[:, None] * axis + sin_t[:, None] * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)


def hull_faces(directions):
    """Triangles of the directions' convex hull, without the flat base of a cap."""
    bm = bmesh.new()
    try:
        verts = [bm.verts.new(d) for d in directions]
        bm.verts.index_update()
        bmesh.ops.convex_hull(bm, input=verts)
        faces = []
        for face in bm.faces:
            centre = face.calc_center_median()
            if face.normal.dot(centre.normalized()) > 0.0:  # the base of a cap faces inward
                faces.append(tuple(v.index for v in face.verts))
        return faces
    finally:
        bm.free()


def box_grid(centre, size, per_side):
    """(targets (n^3, 3), lattice edges) of a grid filling a box of edge `size` around `centre`."""
    axis = np.linspace(-0.5, 0.5, per_side) * size
    grid = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), axis=-1).reshape(-1, 3) + np.asarray(centre)
    index = np.arange(per_side ** 3).reshape(per_side, per_side, per_side)
    edges = []
    for a in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[a], hi[a] = slice(0, -1), slice(1, None)
        edges += list(zip(index[tuple(lo)].ravel().tolist(), index[tuple(hi)].ravel().tolist()))
    return grid, edges


def example_goals(setup, distance):
    """World points (N, 3) each example meets exactly at its parameterization frame: its
    effector's point, or for a pointing cluster the point `distance` along its ray."""
    world = setup.armature.matrix_world
    goals = setup.blender.example_targets(distance / setup.world_scale())[:, :3]
    return np.array([np.asarray(world @ _vec(p)) for p in goals])


def default_sphere(setup, radius):
    """(sphere centre, cap axis) in world space, facing the examples.

    Reaching and pouring: the cap's apex on the examples' middle, its axis from the arm's
    shoulder toward it (the sphere's centre `radius` behind the apex). Pointing: the sphere
    around the examples' mean fingertip, its axis their mean pointing direction.
    """
    arm = setup.armature
    world = arm.matrix_world
    effector = setup.bones[0]
    goals = example_goals(setup, radius)
    if setup.kinds[0] == "POINTING":
        origin = np.asarray(world @ _vec(setup.blender.example_poses().position(effector).mean(axis=0)))
        rays = goals - origin
        axis = (rays / np.linalg.norm(rays, axis=1)[:, None]).mean(axis=0)
        return origin, axis / np.linalg.norm(axis)
    middle = goals.mean(axis=0)
    side = ".L" if effector.endswith((".L", "_L", "Left")) else ".R"
    try:
        shoulder_bone = bone_for_role(arm, f"upper_arm{side}")
        shoulder = np.asarray(world @ arm.data.bones[shoulder_bone].head_local)
    except TrainingError:
        shoulder = np.asarray(world.translation) + np.array([0.0, 0.0, middle[2]])
    axis = middle - shoulder
    if np.linalg.norm(axis) < 1e-6:
        axis = np.array([0.0, -1.0, 0.0])
    axis = axis / np.linalg.norm(axis)
    return middle - radius * axis, axis


def cover_middle(setup, radius=0.8):
    """The middle of what the examples cover (world): the apex of the default sphere's cap."""
    centre, axis = default_sphere(setup, radius)
    return centre + radius * axis


def _vec(p):
    from mathutils import Vector

    return Vector(tuple(float(c) for c in p))


# -- solving -----------------------------------------------------------------------------


@dataclass
class CoverageResult:
    targets: np.ndarray            # (n, 3) world
    faces: list
    edges: list
    reached: dict                  # method -> (n, 3) world effector positions
    errors_mm: dict                # method -> (n,)
    solve_s: dict                  # method -> seconds for the whole batch

    def stats(self, method):
        e = self.errors_mm[method]
        worst = int(np.argmax(e))
        return {"method": method, "count": int(len(e)), "mean_mm": float(e.mean()),
                "median_mm": float(np.median(e)), "max_mm": float(e.max()),
                "share_under_1cm": float(np.mean(e < 10.0)), "worst_index": worst,
                "worst_location": [float(c) for c in self.targets[worst]]}


def solve_coverage(spec, targets_world):
    """Solve every world target with RBF alone and with inverse blending; a CoverageResult."""
    setup = training_setup(spec)
    from mathutils import Matrix

    vectors = np.array([setup.target_vector(Matrix.Translation(_vec(t))) for t in targets_world])
    world = setup.armature.matrix_world
    reached, errors, times = {}, {}, {}
    for method, _label in METHODS:
        batch = setup.blender.solve_batch(vectors, method="rbf" if method == "rbf" else None)
        times[method] = batch.time_s
        points = []
        for i in range(len(vectors)):
            pose = setup.param_pose(batch.result(i))
            points.append(np.asarray(world @ _vec(pose.position(setup.bones[0]))))
        reached[method] = np.array(points)
        errors[method] = _distance_errors(setup, batch.errors[:, 0], reached[method], targets_world)
    return setup, CoverageResult(np.asarray(targets_world, dtype=float), [], [], reached, errors, times)


def _distance_errors(setup, first_errors, reached, targets):
    kind = setup.kinds[0]
    if kind == "POINTING":
        # chordal angle -> how far from the target the pointing ray passes
        angle = 2.0 * np.arcsin(np.clip(first_errors / 2.0, 0.0, 1.0))
        return np.linalg.norm(targets - reached, axis=1) * np.sin(angle) * 1000.0
    if kind in ("POSITION", "PLANAR", "HEIGHT_RANGE"):
        return first_errors * setup.world_scale() * 1000.0
    raise TrainingError(f"cluster '{setup.spec.name}': a coverage map needs a position, planar or pointing "
                        f"constraint first, not {kind.lower()}")


def examples_cap_angle(setup, sphere_centre, axis, radius):
    """Half angle of the cap around `axis` that just holds every example's goal (seen from
    the sphere's centre): the targets then span what the cluster was shown."""
    goals = example_goals(setup, radius) - sphere_centre
    cosines = goals @ axis / np.linalg.norm(goals, axis=1)
    return float(np.clip(np.arccos(np.clip(cosines, -1.0, 1.0)).max(), math.radians(5.0), math.pi))


def coverage_targets(setup, shape, count, radius, cap_angle, per_side, centre=None):
    """(targets (n, 3) world, faces, edges) of a sphere cap or box layout (edge 2 x radius).

    cap_angle <= 0: the cap that just holds the examples (`examples_cap_angle`).
    """
    sphere_centre, axis = default_sphere(setup, radius)
    if shape == "BOX":
        box_centre = sphere_centre + radius * axis if centre is None else np.asarray(centre)
        grid, edges = box_grid(box_centre, 2.0 * radius, per_side)
        return grid, [], edges
    if centre is not None:
        sphere_centre = np.asarray(centre)
    if cap_angle <= 0.0:
        cap_angle = examples_cap_angle(setup, sphere_centre, axis, radius)
    directions = cap_directions(count, axis, cap_angle)
    faces = hull_faces(directions) if count >= 4 else []
    return sphere_centre + radius * directions, faces, []


# -- Blender output ---------------------------------------------------------------------


def error_colors(errors_mm, full_mm=COLOR_FULL_MM):
    """RGBA per error: blue at 0, through green and yellow, red at `full_mm` and beyond."""
    t = np.clip(np.asarray(errors_mm) / full_mm, 0.0, 1.0)
    r = np.clip(2.0 * t, 0.0, 1.0)
    g = np.clip(2.0 * (1.0 - np.abs(t - 0.5) * 2.0), 0.0, 1.0) * 0.8 + 0.2 * (1.0 - t)
    b = np.clip(1.0 - 2.0 * t, 0.0, 1.0)
    return np.column_stack((r, g, b, np.ones_like(t)))


def build_mesh(name, positions, faces, edges, errors_mm, collection):
    """A mesh object of `positions` with point attributes error_mm and error_color."""
    mesh = bpy.data.meshes.get(name)
    if mesh is not None and mesh.users == 0:
        bpy.data.meshes.remove(mesh)
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(p) for p in positions], edges, faces)
    mesh.update()
    values = np.asarray(errors_mm, dtype=np.float32)
    mesh.attributes.new("error_mm", "FLOAT", "POINT").data.foreach_set("value", values)
    colors = mesh.color_attributes.new("error_color", "FLOAT_COLOR", "POINT")
    colors.data.foreach_set("color", error_colors(values).astype(np.float32).ravel())
    mesh.color_attributes.active_color = colors
    obj = bpy.data.objects.get(name)
    if obj is not None and obj.type == "MESH":
        old = obj.data
        obj.data = mesh
        if old.users == 0:
            bpy.data.meshes.remove(old)
    else:
        obj = bpy.data.objects.new(name, mesh)
    if obj.name not in collection.objects:
        collection.objects.link(obj)
    obj.color = (1.0, 1.0, 1.0, 1.0)
    return obj


def coverage_collection(scene):
    collection = bpy.data.collections.get(COLLECTION_NAME)
    if collection is None:
        collection = bpy.data.collections.new(COLLECTION_NAME)
    if collection.name not in scene.collection.children:
        scene.collection.children.link(collection)
    return collection


def write_csv(path, result):
    """Every target: position, reached positions and errors of both methods."""
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["index", "target_x", "target_y", "target_z", "rbf_error_mm", "ib_error_mm",
                         "rbf_x", "rbf_y", "rbf_z", "ib_x", "ib_y", "ib_z"])
        for i, t in enumerate(result.targets):
            writer.writerow([i, *(f"{c:.6f}" for c in t), f"{result.errors_mm['rbf'][i]:.4f}",
                             f"{result.errors_mm['ib'][i]:.4f}", *(f"{c:.6f}" for c in result.reached["rbf"][i]),
                             *(f"{c:.6f}" for c in result.reached["ib"][i])])


def run_coverage(context, spec, shape="SPHERE", count=114, radius=0.8, cap_angle=0.0,
                 per_side=5, centre=None, csv_path=None):
    """Targets -> both methods -> meshes, stats on the Scene, CSV; returns the CoverageResult."""
    setup = training_setup(spec)
    targets, faces, edges = coverage_targets(setup, shape, count, radius, cap_angle, per_side, centre)
    _setup, result = solve_coverage(spec, targets)
    result.faces, result.edges = faces, edges
    scene = context.scene
    settings = scene.demoblend_training
    collection = coverage_collection(scene)
    settings.coverage_stats.clear()
    for method, label in METHODS:
        obj = build_mesh(f"{spec.name} coverage {label}", result.reached[method], faces, edges,
                         result.errors_mm[method], collection)
        obj["demoblend_coverage_method"] = method
        stats = result.stats(method)
        item = settings.coverage_stats.add()
        for key, value in stats.items():
            setattr(item, key, value)
        item.method = label
        item.mesh = obj
    settings.coverage_cluster = spec.name
    if csv_path:
        write_csv(bpy.path.abspath(csv_path), result)
        settings.coverage_csv = csv_path
    return result


def default_csv_path(cluster_name):
    """Next to the saved .blend, else in Blender's temporary folder."""
    safe = bpy.path.clean_name(cluster_name)
    if bpy.data.filepath:
        return f"//{safe}_coverage.csv"
    return os.path.join(bpy.app.tempdir or os.path.dirname(os.path.abspath(".")), f"{safe}_coverage.csv")


def jump_to_worst(context, method_label=None):
    """Put the 3D cursor (and the follow target, if set) on the worst target; returns the stats item."""
    settings = context.scene.demoblend_training
    items = [s for s in settings.coverage_stats if method_label is None or s.method == method_label]
    if not items:
        raise TrainingError("no coverage map yet: run Coverage first")
    item = items[-1]  # inverse blending (the method being trained) unless asked otherwise
    context.scene.cursor.location = item.worst_location
    if settings.target is not None:
        settings.target.location = settings.target.parent.matrix_world.inverted() @ _vec(item.worst_location) \
            if settings.target.parent else _vec(item.worst_location)
    return item
