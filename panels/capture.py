"""The capture sub-panels of the DemoBlend tab: Devices, Calibrate, Stream & Record."""

import bpy

from ..demoblend_addon import bone_map, capture, commands

_STATE_ICONS = {"streaming": "CHECKMARK", "stale": "TIME", "connecting": "SORTTIME", "error": "ERROR",
                "disconnected": "UNLINKED"}


class _CapturePanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "DemoBlend"
    bl_parent_id = "DEMOBLEND_PT_main"


def _device(layout, settings, toggle, *props):
    box = layout.box()
    box.prop(settings, toggle)
    if getattr(settings, toggle):
        col = box.column(align=True)
        for prop in props:
            col.prop(settings, prop)
    return box


class DEMOBLEND_PT_capture_devices(_CapturePanel, bpy.types.Panel):
    bl_idname = "DEMOBLEND_PT_capture_devices"
    bl_label = "Devices"
    bl_order = 10

    def draw(self, context):
        layout = self.layout
        settings = context.scene.demoblend_capture
        session = capture.active_session()
        if session is not None:
            col = layout.column(align=True)
            for line in session.status or ():
                row = col.row(align=True)
                row.alert = line.state == "error"
                row.label(text=f"{line.name}: {line.state}", icon=_STATE_ICONS.get(line.state, "DOT"))
                row.label(text=f"{line.rate_hz:.0f} Hz, {line.drops} dropped")
                if line.state in ("error", "stale", "connecting"):
                    col.label(text=f"    {line.reason}")
            if not session.status:
                col.label(text="Connecting ...", icon="SORTTIME")
        body = layout.column()
        body.enabled = session is None  # the set-up applies when the stream starts
        _device(body, settings, "use_replay", "replay_path", "replay_speed", "replay_loop")
        _device(body, settings, "use_vmc", "vmc_address", "vmc_port", "vmc_mapping")
        _device(body, settings, "use_vrpn", "vrpn_device", "vrpn_sensor_map")
        _device(body, settings, "use_vest", "vest_port", "vest_position_part", "vest_untracked_arms")
        _device(body, settings, "use_glove", "glove_port", "glove_protocol", "glove_hand")
        _device(body, settings, "use_imu", "imu_port", "imu_channel")
        box = body.box()
        box.prop(settings, "use_wiimote")
        if settings.use_wiimote:
            flow = box.grid_flow(columns=3, even_columns=True, align=True)
            phase = context.scene.demoblend.phase
            for item in commands.button_legend_items(commands.WIIMOTE, phase):  # the command table's rows
                flow.label(text=item)
        if settings.use_vmc and settings.vmc_address not in ("127.0.0.1", "localhost", "::1"):
            body.label(text=f"VMC listens on {settings.vmc_address}: open to the network", icon="ERROR")


class DEMOBLEND_PT_capture_calibrate(_CapturePanel, bpy.types.Panel):
    bl_idname = "DEMOBLEND_PT_capture_calibrate"
    bl_label = "Calibrate"
    bl_order = 11

    def draw(self, context):
        layout = self.layout
        settings = context.scene.demoblend_capture
        obj = bone_map.target_armature(context)
        if obj is None:
            layout.label(text="No character armature", icon="INFO")
            return
        store = obj.data.demoblend_calibration
        if store.data:
            col = layout.column(align=True)
            col.label(text=f"{store.kind.title()} calibration, {store.created}", icon="CHECKMARK")
            if store.origin:
                col.label(text=f"From {store.origin}")
            if store.performer:
                col.label(text=f"Performer: {store.performer}")
        else:
            layout.label(text=f"'{obj.name}' is not calibrated", icon="ERROR")
        col = layout.column(align=True)
        col.prop(settings, "performer")
        col.prop(settings, "countdown")
        col.prop(settings, "save_performer_file")
        if settings.save_performer_file:
            col.prop(settings, "calibration_directory")
        row = layout.row(align=True)
        row.operator("demoblend.calibrate", text="Calibrate T-Pose", icon="ARMATURE_DATA")
        row.operator("demoblend.calibration_load", text="", icon="FILEBROWSER")
        if settings.use_replay and settings.replay_path:
            op = layout.operator("demoblend.calibrate", text="From the Take's T-Pose", icon="FILE_MOVIE")
            op.take = settings.replay_path
        _draw_glove(layout, obj, capture.active_session())


def _draw_glove(layout, obj, session):
    """The glove's open-hand / fist captures: which gloves have both, and the two buttons."""
    gloves = capture.glove_summary(obj)  # parsed once per stored calibration, not per redraw
    inputs = session.glove_inputs() if session is not None else []
    if not gloves and not inputs:
        return
    box = layout.box()
    for channel, complete in gloves:
        box.label(text=f"{channel}: " + ("open hand and fist captured" if complete else "half captured"),
                  icon="CHECKMARK" if complete else "ERROR")
    if inputs:
        row = box.row(align=True)
        row.operator("demoblend.glove_calibrate", text="Open Hand", icon="VIEW_PAN").pose = "OPEN"
        row.operator("demoblend.glove_calibrate", text="Fist", icon="HAND").pose = "FIST"


class DEMOBLEND_PT_capture_stream(_CapturePanel, bpy.types.Panel):
    bl_idname = "DEMOBLEND_PT_capture_stream"
    bl_label = "Stream & Record"
    bl_order = 12

    def draw(self, context):
        layout = self.layout
        settings = context.scene.demoblend_capture
        session = capture.active_session()
        if session is None:
            layout.operator("demoblend.stream", text="Stream", icon="PLAY")
            if settings.use_replay and settings.replay_path:
                op = layout.operator("demoblend.stream", text="Process Take File", icon="FILE_MOVIE")
                op.take = settings.replay_path
        else:
            recording = session.is_recording
            row = layout.row(align=True)
            row.scale_y = 1.4
            row.alert = recording
            row.operator("demoblend.record", text="Stop Recording" if recording else "Record",
                         icon="REC" if not recording else "SNAP_FACE").mode = "TOGGLE"
            layout.operator("demoblend.stream_stop", text="Stop Stream (Esc)", icon="CANCEL")
            col = layout.column(align=True)
            if not session.is_calibrated:
                col.label(text="Not calibrated: the rig waits for a T-pose", icon="ERROR")
            col.label(text=f"{len(session.takes)} takes recorded", icon="ACTION")
            if session.takes:
                col.label(text=f"Last: {session.takes[-1]}")
        col = layout.column(align=True)
        col.prop(settings, "hide_deforming_meshes")
        col.prop(settings, "save_raw_takes")
        if settings.save_raw_takes:
            col.prop(settings, "take_directory")
        col.prop(settings, "take_prefix")


classes = (DEMOBLEND_PT_capture_devices, DEMOBLEND_PT_capture_calibrate, DEMOBLEND_PT_capture_stream)
register, unregister = bpy.utils.register_classes_factory(classes)
