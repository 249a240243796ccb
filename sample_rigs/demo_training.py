"""The demo's training stage: clusters -> target Empties -> bakes, coverage, batch, glTF export, pictures.

`run(scene, out_dir)` takes the demo scene after the recording (and modeling) stages -- the
sample humanoid with the shipped takes recorded as Actions -- and does, through the
operators as a pipeline script would:

1. one cluster per gesture (reaching, pointing, pouring): the Modeling stage's if the
   scene has them, else made from the recorded takes (`demoblend.cluster_add`,
   `demoblend.example_add`);
2. hand-picked target Empties per cluster -- between neighbouring demonstrations, and
   one far outside the reaching cover -- each baked (`demoblend.bake`);
3. the hand-picked bakes through Blender's glTF exporter (`demoblend.export_gestures`;
   the exporter takes about half a second per animation, so the sphere's bakes stay out);
4. the paper's coverage map of the reaching cluster (`demoblend.coverage`: 114 targets,
   r = 0.8 m, RBF vs inverse blending) and the same sphere as Empties, batch-baked
   (`demoblend.bake_batch`);
5. `poses.png`, a Workbench contact sheet of the hand-picked bakes at their
   parameterization frames with the target shown; `coverage.png`, the two coverage meshes
   coloured by their error; `report.md`, errors and timings.

Returns a summary dict; `summary["failures"]` lists what went wrong (empty on success).
"""

import json
import math
import pathlib
import sys
import time

import numpy as np

import bpy
from mathutils import Vector

GESTURES = {"reaching": "REACHING", "pointing": "POINTING", "pouring": "POURING"}
SHEET_TILE = (320, 240)
#: pointing targets: this far (m) along the blended finger's ray, so the pictures show them
POINT_DISTANCE = 0.7
TARGET_COLLECTION = "Demo Targets"
SPHERE_COLLECTION = "Demo Coverage Sphere"


def _extension():
    """The enabled DemoBlend package module (bl_ext.<repo>.demoblend)."""
    for name, module in sys.modules.items():
        if name.startswith("bl_ext.") and name.endswith(".demoblend"):
            return name
    raise RuntimeError("DemoBlend is not enabled")


def _module(package, name):
    import importlib

    return importlib.import_module(f"{package}.{name}")


def _rig(scene):
    rig = scene.demoblend.armature
    if rig is None or rig.type != "ARMATURE":
        raise RuntimeError("the demo scene has no DemoBlend character")
    return rig


def ensure_clusters(scene, rig, package):
    """{gesture name: cluster}: the scene's, else made from the recorded takes."""
    model = _module(package, "demoblend_addon.clusters.model")
    out = {}
    for name, gesture in GESTURES.items():
        cluster = model.find_cluster(scene, name)
        if cluster is None:
            cluster = next((c for c in scene.demoblend.clusters if c.gesture == gesture and c.armature == rig), None)
        if cluster is None:
            takes = sorted((a for a in bpy.data.actions if a.name.startswith(name + "_")
                            and a.get("demoblend_take_file")), key=lambda a: a.name)
            if len(takes) < 2:
                continue
            bpy.context.view_layer.objects.active = rig
            bpy.ops.demoblend.cluster_add(name=name, gesture=gesture)
            for action in takes:
                bpy.ops.demoblend.example_add(action=action.name)
            cluster = model.find_cluster(scene, name)
        out[name] = cluster
    return out


def _collection(scene, name):
    collection = bpy.data.collections.get(name) or bpy.data.collections.new(name)
    if collection.name not in scene.collection.children:
        scene.collection.children.link(collection)
    return collection


def _empty(collection, name, location, size=0.04):
    obj = bpy.data.objects.get(name) or bpy.data.objects.new(name, None)
    obj.empty_display_type = "SPHERE"
    obj.empty_display_size = size
    obj.location = tuple(location)
    if obj.name not in collection.objects:
        collection.objects.link(obj)
    return obj


def pick_targets(scene, rig, clusters, package):
    """Hand-picked target Empties: the even blend of each of two pairs of neighbouring
    demonstrations (a target the cluster reaches), and one far reach outside the cover."""
    problem = _module(package, "demoblend_addon.training.problem")
    collection = _collection(scene, TARGET_COLLECTION)
    picked = []
    for name, cluster in clusters.items():
        setup = problem.training_setup(problem.spec_from_cluster(cluster))
        blender = setup.blender
        points = blender.example_poses().position(setup.bones[0])
        d = np.linalg.norm(points[:, None] - points[None], axis=-1) + np.eye(len(points)) * 1e9
        used = set()
        while len(used) < 4 and np.isfinite(d).any() and d.min() < 1e9:
            a, b = (int(i) for i in np.unravel_index(np.argmin(d), d.shape))
            d[a, b] = d[b, a] = 1e9
            if a in used or b in used:
                continue
            used |= {a, b}
            pose = blender.world_pose((np.array([a, b]), np.array([0.5, 0.5])))
            parts = [c.target_met_by(pose.position(c.effector), pose.rotation(c.effector), POINT_DISTANCE)
                     for c in blender.constraints.constraints]
            location = rig.matrix_world @ Vector(tuple(parts[-1][:3]))  # pouring: the cup below the hand
            picked.append((name, _empty(collection, f"{name}_target_{len(picked) + 1}", location)))
        if name == "reaching":
            far = rig.matrix_world @ Vector(points.mean(axis=0) + np.array([0.0, -0.6, 0.3]))
            picked.append((name, _empty(collection, "reaching_target_far", far)))
    bpy.context.view_layer.update()
    return picked


def bake_picked(picked):
    rows, failures = [], []
    for cluster, target in picked:
        t0 = time.perf_counter()
        result = bpy.ops.demoblend.bake(cluster=cluster, target=target.name)
        seconds = time.perf_counter() - t0
        action = bpy.data.actions.get(f"{cluster}_{target.name}")
        if result != {"FINISHED"} or action is None:
            failures.append(f"bake of '{cluster}' toward '{target.name}' failed")
            continue
        rows.append({"cluster": cluster, "target": target.name, "action": action.name,
                     "kinds": json.loads(action["demoblend_error_kinds"]), "errors": list(action["demoblend_errors"]),
                     "reached": bool(action["demoblend_reached"]), "residual_mm": action["demoblend_baked_vs_solver_mm"],
                     "solve_ms": action["demoblend_solve_ms"], "bake_s": seconds,
                     "param_frame": int(action.pose_markers["param"].frame)})
        if action["demoblend_baked_vs_solver_mm"] > 1.0:
            failures.append(f"'{action.name}': Blender pose {action['demoblend_baked_vs_solver_mm']:.3f} mm from the solver")
    expected_unreached = {"reaching_target_far"}
    for row in rows:
        if not row["reached"] and row["target"] not in expected_unreached:
            failures.append(f"'{row['action']}' does not reach its target (errors {row['errors']})")
    return rows, failures


def sphere_targets(scene, rig, cluster_name, package, count=114, radius=0.8):
    problem = _module(package, "demoblend_addon.training.problem")
    coverage = _module(package, "demoblend_addon.training.coverage")
    cluster = _module(package, "demoblend_addon.clusters.model").find_cluster(scene, cluster_name)
    setup = problem.training_setup(problem.spec_from_cluster(cluster))
    targets, _faces, _edges = coverage.coverage_targets(setup, "SPHERE", count, radius, 0.0, 5)
    collection = _collection(scene, SPHERE_COLLECTION)
    for i, p in enumerate(targets):
        _empty(collection, f"sphere_{i:03d}", p, size=0.015)
    bpy.context.view_layer.update()
    return collection


# -- pictures -------------------------------------------------------------------------------


def _stand_in_body(rig):
    """A mesh of one thin box per bone, skinned rigidly to the rig, so Workbench can show poses."""
    verts, faces, groups = [], [], []
    for bone in rig.data.bones:
        head, tail = bone.head_local, bone.tail_local
        axis = tail - head
        length = axis.length
        if length < 1e-6:
            continue
        width = max(0.01, min(0.035, 0.12 * length))
        side = axis.orthogonal().normalized() * width
        up = axis.cross(side).normalized() * width
        base = len(verts)
        for end in (head, tail):
            for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                verts.append(end + side * sx + up * sy)
        faces += [(base + 0, base + 1, base + 2, base + 3), (base + 7, base + 6, base + 5, base + 4)]
        faces += [(base + i, base + 4 + i, base + 4 + (i + 1) % 4, base + (i + 1) % 4) for i in range(4)]
        groups.append((bone.name, range(base, base + 8)))
    mesh = bpy.data.meshes.new("DemoBlend stand-in body")
    mesh.from_pydata([tuple(v) for v in verts], [], faces)
    body = bpy.data.objects.new(mesh.name, mesh)
    bpy.context.scene.collection.objects.link(body)
    for name, indices in groups:
        body.vertex_groups.new(name=name).add(list(indices), 1.0, "REPLACE")
    body.modifiers.new("Armature", "ARMATURE").object = rig
    body.matrix_world = rig.matrix_world
    body.color = (0.75, 0.75, 0.8, 1.0)
    return body


def _marker(location, color=(1.0, 0.15, 0.1, 1.0), radius=0.035):
    mesh = bpy.data.meshes.new("DemoBlend target marker")
    import bmesh

    bm = bmesh.new()
    bmesh.ops.create_uvsphere(bm, u_segments=16, v_segments=8, radius=radius)
    bm.to_mesh(mesh)
    bm.free()
    obj = bpy.data.objects.new(mesh.name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location
    obj.color = color
    return obj


def _camera(scene, look_at, offset, ortho_scale):
    """An orthographic camera at `look_at + offset` looking at `look_at`, framing `ortho_scale` m."""
    data = bpy.data.cameras.new("DemoBlend demo camera")
    data.type = "ORTHO"
    data.ortho_scale = ortho_scale
    camera = bpy.data.objects.new(data.name, data)
    scene.collection.objects.link(camera)
    camera.location = Vector(look_at) + Vector(offset)
    camera.rotation_euler = (Vector(look_at) - camera.location).to_track_quat("-Z", "Y").to_euler()
    scene.camera = camera
    return camera


def _render(scene, path, size, color_type="OBJECT"):
    scene.render.engine = "BLENDER_WORKBENCH"
    shading = scene.display.shading
    shading.light = "STUDIO"
    shading.color_type = color_type
    scene.render.resolution_x, scene.render.resolution_y = size
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)


def _sheet(tiles, columns, path):
    """Compose rendered PNG tiles into one image (rows top to bottom) and save it."""
    width, height = SHEET_TILE
    rows = math.ceil(len(tiles) / columns)
    canvas = np.ones((rows * height, columns * width, 4), dtype=np.float32)
    for i, tile in enumerate(tiles):
        image = bpy.data.images.load(str(tile))
        pixels = np.empty(image.size[0] * image.size[1] * 4, dtype=np.float32)
        image.pixels.foreach_get(pixels)
        pixels = pixels.reshape(image.size[1], image.size[0], 4)[:height, :width]
        row, col = divmod(i, columns)
        y0 = (rows - 1 - row) * height  # Blender images start at the bottom row
        canvas[y0:y0 + pixels.shape[0], col * width:col * width + pixels.shape[1]] = pixels
        bpy.data.images.remove(image)
        pathlib.Path(tile).unlink()
    sheet = bpy.data.images.new("DemoBlend sheet", columns * width, rows * height, alpha=True)
    sheet.pixels.foreach_set(canvas.ravel())
    sheet.filepath_raw = str(path)
    sheet.file_format = "PNG"
    sheet.save()
    bpy.data.images.remove(sheet)


def contact_sheet(scene, rig, rows, out_dir, columns=3):
    """poses.png: each hand-picked bake at its parameterization frame, the target in red.

    The rig's own skinned body shows the pose (a stand-in of one box per bone when it has
    none); every other mesh (the coverage maps) is kept out of the picture.
    """
    skinned = [o for o in scene.objects if o.type == "MESH" and any(
        m.type == "ARMATURE" and m.object == rig for m in o.modifiers)]
    body = None if skinned else _stand_in_body(rig)
    others = [o for o in scene.objects if o.type == "MESH" and o not in skinned and o is not body
              and not o.hide_render]
    for obj in others:
        obj.hide_render = True
    # The character faces -Y: the camera stands in front of it, to its right, at chest height.
    chest = rig.matrix_world @ Vector((-0.2, -0.3, 0.95))
    camera = _camera(scene, chest, rig.matrix_world.to_3x3() @ Vector((1.5, -3.0, 0.5)), 3.0)
    previous = (rig.animation_data.action if rig.animation_data else None, scene.frame_current)
    tiles = []
    try:
        for i, row in enumerate(rows):
            rig.animation_data.action = bpy.data.actions[row["action"]]
            scene.frame_set(row["param_frame"])
            marker = _marker(bpy.data.objects[row["target"]].matrix_world.translation)
            tile = pathlib.Path(out_dir) / f"_pose_{i:02d}.png"
            try:
                _render(scene, tile, SHEET_TILE)
            finally:
                bpy.data.meshes.remove(marker.data)
            tiles.append(tile)
        _sheet(tiles, columns, pathlib.Path(out_dir) / "poses.png")
    finally:
        rig.animation_data.action = previous[0]
        scene.frame_set(previous[1])
        for obj in others:
            obj.hide_render = False
        if body is not None:
            bpy.data.meshes.remove(body.data)
        bpy.data.cameras.remove(camera.data)
    return pathlib.Path(out_dir) / "poses.png"


def coverage_picture(scene, out_dir):
    """coverage.png: the RBF and inverse-blending meshes side by side, coloured by their error."""
    settings = scene.demoblend_training
    meshes = [item.mesh for item in settings.coverage_stats]
    points = np.array([tuple(v.co) for m in meshes for v in m.data.vertices])
    centre = Vector(points.mean(axis=0))
    extent = float(np.ptp(points, axis=0).max())
    hidden = [o for o in scene.objects if o not in meshes and not o.hide_render]
    for obj in hidden:
        obj.hide_render = True
    camera = _camera(scene, centre, (0.0, -3.0, 0.3), 1.3 * extent)
    tiles = []
    try:
        for i, mesh in enumerate(meshes):
            for other in meshes:
                other.hide_render = other is not mesh
            tile = pathlib.Path(out_dir) / f"_coverage_{i}.png"
            _render(scene, tile, SHEET_TILE, color_type="VERTEX")
            tiles.append(tile)
        _sheet(tiles, len(tiles), pathlib.Path(out_dir) / "coverage.png")
    finally:
        for obj in hidden + meshes:
            obj.hide_render = False
        bpy.data.cameras.remove(camera.data)
    return pathlib.Path(out_dir) / "coverage.png"


# -- the stage ---------------------------------------------------------------------------


def _fmt_error(kind, value):
    return f"{value * 1000:.2f} mm" if kind in ("position", "planar", "height_range") else \
        f"{math.degrees(2 * math.asin(min(value / 2, 1.0))):.3f} deg"


def write_report(path, summary):
    lines = ["# DemoBlend training stage", "",
             f"Blender {bpy.app.version_string}; stage time {summary['seconds']:.1f} s.", "",
             "## Hand-picked bakes", "",
             "| cluster | target | Action | error | reached | Blender vs solver | solve |",
             "|---|---|---|---|---|---|---|"]
    for row in summary["bakes"]:
        errors = ", ".join(f"{k} {_fmt_error(k, e)}" for k, e in zip(row["kinds"], row["errors"]))
        lines.append(f"| {row['cluster']} | {row['target']} | {row['action']} | {errors} | "
                     f"{'yes' if row['reached'] else 'no (outside the cover)'} | {row['residual_mm']:.4f} mm | "
                     f"{row['solve_ms']:.2f} ms |")
    lines += ["", "## Coverage (reaching, 114 targets on r = 0.8 m)", "",
              "| method | mean | median | max | under 1 cm |", "|---|---|---|---|---|"]
    for stat in summary["coverage"]:
        lines.append(f"| {stat['method']} | {stat['mean_mm']:.2f} mm | {stat['median_mm']:.2f} mm | "
                     f"{stat['max_mm']:.2f} mm | {stat['share_under_1cm'] * 100:.0f}% |")
    batch = summary["batch"]
    lines += ["", "## Batch bake of the coverage sphere", "", batch, "",
              "## Export", "", *(f"- `{p}`" for p in summary["exported"]), "",
              "## Timings", "", *(f"- {k}: {v:.2f} s" for k, v in summary["timings"].items()), ""]
    if summary["failures"]:
        lines += ["## Failures", "", *(f"- {f}" for f in summary["failures"]), ""]
    pathlib.Path(path).write_text("\n".join(lines))


def run(scene, out_dir):
    """The training stage on the demo scene; writes its files to `out_dir`, returns a summary."""
    started = time.perf_counter()
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    package = _extension()
    rig = _rig(scene)
    timings = {}
    failures = []

    t0 = time.perf_counter()
    clusters = ensure_clusters(scene, rig, package)
    missing = set(GESTURES) - set(clusters)
    if missing:
        failures.append(f"no cluster for {', '.join(sorted(missing))} (no recorded takes?)")
    picked = pick_targets(scene, rig, clusters, package)
    rows, bake_failures = bake_picked(picked)
    failures += bake_failures
    timings["clusters, targets and bakes"] = time.perf_counter() - t0

    # The hand-picked gestures go to the game, before the batch: the sphere's 114 bakes stay in
    # the file (Blender's exporters take about half a second per animation).
    t0 = time.perf_counter()
    exported = []
    if bpy.ops.demoblend.export_gestures(directory=str(out_dir), name="gestures", formats={"GLTF"}) == {"FINISHED"}:
        exported = [str(out_dir / "gestures.gltf"), str(out_dir / "gestures.bin"), str(out_dir / "gestures.json")]
    else:
        failures.append("glTF export failed")
    timings["glTF export"] = time.perf_counter() - t0

    coverage_stats, batch_text = [], "not run (no reaching cluster)"
    if "reaching" in clusters:
        t0 = time.perf_counter()
        if bpy.ops.demoblend.coverage(cluster="reaching", count=114, radius=0.8,
                                      csv_path=str(out_dir / "coverage.csv")) != {"FINISHED"}:
            failures.append("coverage map failed")
        coverage_stats = [{"method": s.method, "mean_mm": s.mean_mm, "median_mm": s.median_mm, "max_mm": s.max_mm,
                           "share_under_1cm": s.share_under_1cm} for s in scene.demoblend_training.coverage_stats]
        timings["coverage map"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        sphere = sphere_targets(scene, rig, "reaching", package)
        if bpy.ops.demoblend.bake_batch(cluster="reaching", collection=sphere.name) != {"FINISHED"}:
            failures.append("batch bake of the coverage sphere failed")
        batch_text = scene.demoblend_training.last_report
        timings["batch bake, 114 targets"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    pictures = []
    try:
        pictures.append(str(contact_sheet(scene, rig, rows, out_dir)))
        if coverage_stats:
            pictures.append(str(coverage_picture(scene, out_dir)))
    except RuntimeError as exc:  # a render that cannot run here (no GPU context)
        failures.append(f"rendering the pictures failed: {exc}")
    timings["pictures"] = time.perf_counter() - t0

    summary = {"bakes": rows, "coverage": coverage_stats, "batch": batch_text, "exported": exported,
               "pictures": pictures, "timings": timings, "failures": failures,
               "seconds": time.perf_counter() - started}
    write_report(out_dir / "report.md", summary)
    summary["report"] = str(out_dir / "report.md")
    return summary
