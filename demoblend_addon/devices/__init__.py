"""Device layer: sources, parsers and take files. Pure Python, never imports bpy."""
