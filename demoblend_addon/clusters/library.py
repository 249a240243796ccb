"""Cluster libraries: a cluster's example Actions as assets in a .blend, and back into a scene.

`export_cluster` writes one library .blend per cluster: its example Actions marked as
assets in the catalog named after the cluster, plus the cluster's armature. The catalog
goes into `blender_assets.cats.txt` beside the library (merged with the catalogs already
there), so a folder of cluster libraries registered as an asset library shows each cluster
as a catalog in the Asset Browser of any file. Each exported Action carries the cluster's
settings as the `cluster` metadata (JSON), which `import_clusters` reads to rebuild the
cluster in another scene. The current file is left as it was: assets marks and metadata
are set only while the library is written.
"""

import os
import uuid

import bpy

from .. import actions
from . import model

CATALOG_FILE = "blender_assets.cats.txt"
CATALOG_HEADER = (
    "# This is an Asset Catalog Definition file for Blender.\n"
    "#\n"
    "# Empty lines and lines starting with `#` will be ignored.\n"
    "# The first non-ignored line should be the version indicator.\n"
    '# Other lines are of the format "UUID:catalog/path/for/assets:simple catalog name"\n'
    "\n"
    "VERSION 1\n"
    "\n"
)
#: `actions.metadata` key holding the exported cluster's description
CLUSTER_KEY = "cluster"
LIBRARY_FORMAT = 1
ASSET_TAG = "DemoBlend example"


# ---------------------------------------------------------------------------------------
# Catalogs
# ---------------------------------------------------------------------------------------


def catalog_path(name):
    """The catalog path of a cluster: its name, without the catalog file's separators."""
    cleaned = "".join("-" if c in "/\\:\n\r" else c for c in name).strip()
    return cleaned or "Cluster"


def read_catalogs(path):
    """{catalog path: UUID} of a catalog definition file (empty when it does not exist)."""
    catalogs = {}
    if not os.path.exists(path):
        return catalogs
    with open(path, encoding="utf-8") as handle:
        for number, line in enumerate(handle, 1):
            line = line.strip()
            if not line or line.startswith("#") or line.startswith("VERSION"):
                continue
            parts = line.split(":")
            if len(parts) < 2:
                raise model.ClusterError(f"{path}, line {number}: not a catalog line ('UUID:path:name')")
            try:
                uuid.UUID(parts[0])
            except ValueError:
                raise model.ClusterError(f"{path}, line {number}: '{parts[0]}' is not a catalog UUID") from None
            catalogs[parts[1]] = parts[0]
    return catalogs


def ensure_catalog(directory, name):
    """The UUID of catalog `name` in `directory`'s catalog file, added to the file if new."""
    path = os.path.join(directory, CATALOG_FILE)
    catalogs = read_catalogs(path)
    catalog = catalog_path(name)
    if catalog in catalogs:
        return catalogs[catalog]
    catalog_id = str(uuid.uuid4())
    if os.path.exists(path):
        with open(path, encoding="utf-8") as handle:
            text = handle.read()
        if text and not text.endswith("\n"):
            text += "\n"
    else:
        text = CATALOG_HEADER
    text += f"{catalog_id}:{catalog}:{catalog.replace('/', '-')}\n"
    temporary = path + ".tmp"
    with open(temporary, "w", encoding="utf-8") as handle:
        handle.write(text)
    os.replace(temporary, path)
    return catalog_id


# ---------------------------------------------------------------------------------------
# Export
# ---------------------------------------------------------------------------------------


def cluster_description(cluster, index):
    """The JSON-able description an exported example carries: the cluster and its place in it."""
    return {
        "format": LIBRARY_FORMAT,
        "name": cluster.name,
        "index": index,
        "armature": cluster.armature.name if cluster.armature is not None else "",
        "settings": {key: getattr(cluster, key) for key in model.CLUSTER_SETTINGS},
        "constraints": [{key: getattr(c, key) for key in model.CONSTRAINT_SETTINGS} for c in cluster.constraints],
    }


def _checked_blend_path(filepath):
    filepath = bpy.path.abspath(filepath or "")
    if not filepath.lower().endswith(".blend"):
        raise model.ClusterError(f"'{filepath}' is not a .blend file path")
    return os.path.abspath(filepath)


def export_cluster(cluster, filepath):
    """Write `cluster` into the library `filepath`; returns (catalog UUID, Actions written).

    Refused (ClusterError, nothing written): no armature (a library cluster brings its
    character, or its examples could not be imported back), no example Actions, the open
    file's own path.
    """
    filepath = _checked_blend_path(filepath)
    if bpy.data.filepath and os.path.abspath(bpy.data.filepath) == filepath:
        raise model.ClusterError("a cluster library cannot be the open file itself: choose another file")
    present = [(i, action) for i, (_example, action) in enumerate(model.example_actions(cluster))
               if action is not None]
    if not present:
        raise model.ClusterError(f"cluster '{cluster.name}' has no example Actions to export")
    if cluster.armature is None:
        raise model.ClusterError(f"cluster '{cluster.name}' has no armature: set its character before exporting")
    directory = os.path.dirname(filepath)
    os.makedirs(directory, exist_ok=True)
    catalog_id = ensure_catalog(directory, cluster.name)
    saved = [_mark_for_library(action, cluster, index, catalog_id) for index, action in present]
    try:
        written = {action for _index, action in present}
        if cluster.armature is not None:
            written.add(cluster.armature)
        bpy.data.libraries.write(filepath, written, fake_user=True)
    finally:
        for action, state in zip((a for _i, a in present), saved):
            _restore_asset_state(action, state)
    return catalog_id, [action for _index, action in present]


def _mark_for_library(action, cluster, index, catalog_id):
    """Mark `action` as an asset of the cluster's catalog; returns what to restore afterwards."""
    data = action.asset_data
    state = {
        "asset": None if data is None else (data.catalog_id, data.description),
        "metadata": action.get(actions.PROP_PREFIX + CLUSTER_KEY),
        "fake_user": action.use_fake_user,
    }
    action.asset_mark()
    data = action.asset_data
    data.catalog_id = catalog_id
    data.description = f"Example {index + 1} of the {cluster.gesture.lower()} cluster '{cluster.name}'"
    if data.tags.get(ASSET_TAG) is None:
        data.tags.new(ASSET_TAG)
    actions.set_metadata(action, {CLUSTER_KEY: cluster_description(cluster, index)})
    return state


def _restore_asset_state(action, state):
    if state["asset"] is None:
        action.asset_clear()
    else:
        action.asset_data.catalog_id, action.asset_data.description = state["asset"]
    key = actions.PROP_PREFIX + CLUSTER_KEY
    if state["metadata"] is None:
        action.pop(key, None)
    else:
        action[key] = state["metadata"]
    action.use_fake_user = state["fake_user"]


# ---------------------------------------------------------------------------------------
# Import
# ---------------------------------------------------------------------------------------


def import_clusters(scene, filepath, name=""):
    """Append the cluster `name` (default: every cluster) of a library into `scene`; returns them.

    Refused (ClusterError, nothing added): no such file, no DemoBlend cluster in it (or not
    `name`), a cluster name `scene` already uses.
    """
    filepath = _checked_existing(filepath)
    # One append for the Actions and the armatures, so an armature's own Action is the very
    # Action appended as an example, not a second copy of it.
    loaded_actions, loaded_objects = _append_library(filepath)
    groups = {}
    for action in loaded_actions:
        description = actions.metadata(action, CLUSTER_KEY)
        if (isinstance(description, dict) and description.get("format") == LIBRARY_FORMAT
                and isinstance(description.get("name"), str) and (not name or description["name"] == name)):
            groups.setdefault(description["name"], []).append((description, action))
    wanted_armatures = {members[0][0].get("armature", "") for members in groups.values()}
    armatures = {}
    for obj in loaded_objects:
        if obj.type == "ARMATURE" and obj.get(_LIBRARY_NAME_KEY) in wanted_armatures:
            armatures[obj.pop(_LIBRARY_NAME_KEY)] = obj
    kept_actions = {action for members in groups.values() for _description, action in members}
    created = []
    try:
        if not groups:
            what = f"no cluster '{name}'" if name else "no DemoBlend cluster"
            raise model.ClusterError(f"'{filepath}' holds {what}")
        taken = [cluster_name for cluster_name in groups if model.find_cluster(scene, cluster_name) is not None]
        if taken:
            raise model.ClusterError(f"there is already a cluster named '{taken[0]}': rename it before importing")
        for obj in armatures.values():
            scene.collection.objects.link(obj)
        for cluster_name, members in sorted(groups.items()):
            members.sort(key=lambda member: member[0].get("index", 0))
            description = members[0][0]
            armature = armatures.get(description.get("armature", ""))
            cluster = model.add_cluster(scene, cluster_name, description["settings"].get("gesture", "CUSTOM"), armature)
            created.append(cluster)
            _apply_description(cluster, description)
            for _description, action in members:
                action.asset_clear()
                action.pop(actions.PROP_PREFIX + CLUSTER_KEY, None)
                model.add_example(cluster, action, make_active=False)
            cluster.active_example_index = 0
    except Exception:
        for cluster in reversed(created):
            model.remove_cluster(scene, cluster)
        _remove_appended(loaded_actions, loaded_objects)
        raise
    _remove_appended([a for a in loaded_actions if a not in kept_actions],
                     [o for o in loaded_objects if o not in armatures.values()])
    model.set_active_cluster(scene, created[-1])
    return created


def _checked_existing(filepath):
    filepath = _checked_blend_path(filepath)
    if not os.path.isfile(filepath):
        raise model.ClusterError(f"there is no library file '{filepath}'")
    return filepath


# the library-side name of an appended object (appending may rename it: "Rig" -> "Rig.001")
_LIBRARY_NAME_KEY = "_demoblend_library_name"


def _append_library(filepath):
    """Append every Action and object of a library: (Actions, objects), objects not linked yet."""
    try:
        with bpy.data.libraries.load(filepath, link=False) as (source, target):
            target.actions = list(source.actions)
            target.objects = list(source.objects)
            object_names = list(source.objects)
    except OSError as exc:
        raise model.ClusterError(f"'{filepath}' cannot be read as a .blend library: {exc}") from None
    objects = []
    for library_name, obj in zip(object_names, target.objects):
        if obj is not None:
            obj[_LIBRARY_NAME_KEY] = library_name
            objects.append(obj)
    return [action for action in target.actions if action is not None], objects


def _remove_appended(loaded_actions, loaded_objects):
    for obj in loaded_objects:
        data = obj.data
        bpy.data.objects.remove(obj)
        if isinstance(data, bpy.types.Armature) and data.users == 0:
            bpy.data.armatures.remove(data)
    for action in loaded_actions:  # fresh appends: nothing outside this import uses them
        bpy.data.actions.remove(action)


def _apply_description(cluster, description):
    settings = description.get("settings", {})
    for key in model.CLUSTER_SETTINGS:
        if key in settings:
            try:
                setattr(cluster, key, settings[key])
            except (TypeError, ValueError) as exc:
                raise model.ClusterError(f"cluster '{cluster.name}': bad setting {key}={settings[key]!r} ({exc})") \
                    from None
    constraints = description.get("constraints")
    if isinstance(constraints, list):
        cluster.constraints.clear()
        for values in constraints:
            constraint = cluster.constraints.add()
            for key in model.CONSTRAINT_SETTINGS:
                if isinstance(values, dict) and key in values:
                    try:
                        setattr(constraint, key, values[key])
                    except (TypeError, ValueError) as exc:
                        raise model.ClusterError(
                            f"cluster '{cluster.name}': bad constraint {key}={values[key]!r} ({exc})") from None
