"""The poll helpers of DemoBlend's operators: the character, the running stream (not registered)."""

from ..demoblend_addon import bone_map, capture


def character(cls, context, need_map=False):
    """The character armature an operator works on, or None with the reason set as poll message."""
    obj = bone_map.target_armature(context)
    if obj is None:
        cls.poll_message_set("Set a DemoBlend character, or make an armature active")
        return None
    if obj.mode == "EDIT":
        cls.poll_message_set(f"Leave Edit Mode of '{obj.name}' first")
        return None
    if need_map and not bone_map.has_bone_map(obj):
        cls.poll_message_set(f"'{obj.name}' has no bone map yet: detect it first")
        return None
    return obj


def running_stream(cls, message="Start the stream first"):
    """The running LiveSession, or None with `message` set as poll message."""
    session = capture.active_session()
    if session is None:
        cls.poll_message_set(message)
    return session
