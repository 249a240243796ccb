"""A checking stand-in for `UILayout`, to run panels' draw code in background mode.

Background Blender draws no regions, so a panel's `draw()` never runs there. This layout
runs it against the real data: every property a panel shows must exist in that data's RNA,
every operator it offers must be registered with the properties it sets, every UIList it
uses must be a registered type. It records what was drawn as (kind, value) pairs.
"""

import types

import bpy


class CheckingLayout:
    def __init__(self, log):
        self.log = log
        self.enabled = True
        self.alert = False
        self.active = True
        self.scale_y = 1.0
        self.use_property_split = False
        self.use_property_decorate = True

    def _child(self, *_args, **_kwargs):
        return CheckingLayout(self.log)

    row = column = box = split = grid_flow = column_flow = _child

    def separator(self, **_kwargs):
        pass

    def label(self, text="", **_kwargs):
        self.log.append(("label", text))

    def prop(self, data, propname, **_kwargs):
        assert propname in data.bl_rna.properties, f"{type(data).__name__} has no property {propname!r}"
        self.log.append(("prop", propname))

    def prop_search(self, data, propname, search_data, search_propname, **_kwargs):
        assert propname in data.bl_rna.properties, propname
        assert search_propname in search_data.bl_rna.properties, search_propname
        self.log.append(("prop_search", getattr(data, propname)))

    def operator(self, idname, **_kwargs):
        module, name = idname.split(".")
        assert hasattr(getattr(bpy.ops, module), name), f"no operator {idname}"
        self.log.append(("operator", idname))
        rna = getattr(getattr(bpy.ops, module), name).get_rna_type()
        log = self.log

        class Properties:
            """The operator's properties as the panel sets them: each must exist."""

            def __setattr__(self, key, value):
                assert key in rna.properties, f"{idname} has no property {key!r}"
                log.append(("operator property", f"{idname}.{key}={value}"))

        return Properties()

    def template_list(self, list_type, _list_id, data, propname, active_data, active_propname, **_kwargs):
        assert hasattr(bpy.types, list_type), list_type
        assert propname in data.bl_rna.properties and active_propname in active_data.bl_rna.properties
        self.log.append(("template_list", propname))


def draw(panel_class, context=None):
    """Run `panel_class.draw` on a checking layout; the (kind, value) log of what it drew."""
    log = []
    panel_class.draw(types.SimpleNamespace(layout=CheckingLayout(log)), context or bpy.context)
    return log


def labels(log):
    return [value for kind, value in log if kind == "label"]
