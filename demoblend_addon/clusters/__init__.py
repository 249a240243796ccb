"""Clusters of example Actions (paper §4, the modeling phase): data model, editing, display, libraries.

`properties` holds the PropertyGroups saved on the Scene (CLUSTERS_SCHEMA.md), `model` the
bounded accessors and edits every operator and command calls, `display` the active
example on the armature and the timeline, `library` the asset-library export and import,
`bvh_import` examples from BVH files; `clips` (the training phase's) samples examples
for the solver.
"""
