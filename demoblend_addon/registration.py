"""Registration of a package's modules: in order, and in reverse order on unregister.

Like `bpy.utils.register_classes_factory`, for modules that each have `register()` and
`unregister()`; the root package, `operators` and `panels` all use it. No bpy import here.
"""


def register_modules_factory(modules):
    """(register, unregister) functions calling each module's own, in order / in reverse."""
    modules = tuple(modules)

    def register():
        for module in modules:
            module.register()

    def unregister():
        for module in reversed(modules):
            module.unregister()

    return register, unregister
