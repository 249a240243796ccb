"""Operators of the live capture: stream (modal; execute runs a take file), record, calibrate (T-pose, glove)."""

import math
import os

import bpy

from ..demoblend_addon import bone_map, capture
from ..demoblend_addon.errors import report_exception

# Seconds between two pumps of the streaming modal: above Blender's 5 ms idle sleep, and
# well above any tracker's frame time, so each tick has new data and a pose to show.
TIMER_STEP_S = 1.0 / 120.0


def _character(cls, context):
    obj = bone_map.target_armature(context)
    if obj is None:
        cls.poll_message_set("Set a DemoBlend character (or make an armature active) first")
        return None
    if obj.mode == "EDIT":
        cls.poll_message_set(f"Leave Edit Mode of '{obj.name}' first")
        return None
    return obj


def _report_messages(operator, messages):
    for level, text in messages:
        operator.report({level}, text)


def classify_event(event):
    """What the streaming modal does with an event: 'TIMER', 'STOP', 'UNDO' or 'PASS'."""
    if event.type == "TIMER":
        return "TIMER"
    if event.type == "ESC" and event.value == "PRESS":
        return "STOP"
    if event.type == "Z" and event.value == "PRESS" and (event.ctrl or event.oskey):
        return "UNDO"  # undo and redo (with shift) alike
    return "PASS"


UNDO_REFUSED = "Undo is off while streaming (the live pose is not an undo step): press Esc to stop first"


class DEMOBLEND_OT_stream(bpy.types.Operator):
    """Stream the configured devices onto the character (Esc stops); with a take file, process the take and record its demonstrations"""

    bl_idname = "demoblend.stream"
    bl_label = "Stream"
    # No UNDO: streaming only poses the rig; each recorded take pushes its own undo step.
    bl_options = {"REGISTER"}

    take: bpy.props.StringProperty(
        name="Take File",
        description="Process this take file (blocking) instead of streaming the configured devices",
        subtype="FILE_PATH")
    record: bpy.props.BoolProperty(
        name="Record",
        description="Record each demonstration (WiiMote A ... A) of the take into its own Action",
        default=True)
    calibration: bpy.props.EnumProperty(
        name="Calibration",
        description="Which T-pose calibration maps the take",
        items=(("TAKE", "From the Take", "Calibrate from the take's T-pose (before its first A press)"),
               ("STORED", "Stored", "Use the calibration stored on the character")),
        default="TAKE")
    speed: bpy.props.FloatProperty(
        name="Speed", description="Replay rate of the take (0: as fast as possible)", default=0.0, min=0.0)
    duration: bpy.props.FloatProperty(
        name="Duration",
        description="Without a take file, in background mode: stream the configured devices this many seconds",
        default=10.0, min=0.0, subtype="TIME_ABSOLUTE", unit="TIME_ABSOLUTE")
    timeout: bpy.props.FloatProperty(
        name="Timeout", description="Give up on a take that has not finished after this many seconds",
        default=600.0, min=1.0)

    @classmethod
    def poll(cls, context):
        if _character(cls, context) is None:
            return False
        if capture.active_session() is not None:
            cls.poll_message_set("A stream is already running (Esc or Stop ends it)")
            return False
        return True

    def execute(self, context):
        obj = bone_map.target_armature(context)
        try:
            if self.take:
                session = capture.run_take(
                    context, obj, bpy.path.abspath(self.take), record=self.record, calibration=self.calibration,
                    speed=self.speed or None, timeout_s=self.timeout,
                    performer_path=self._performer_path(context), performer=context.scene.demoblend_capture.performer)
            else:
                session = capture.run_live(context, obj, self.duration)
        except Exception as exc:  # noqa: BLE001 - report_exception tells domain errors from bugs
            return report_exception(self, exc)
        _report_messages(self, [m for m in session.pop_messages() if m[0] != "INFO"])
        if session.takes:
            capture.push_undo_step(f"DemoBlend: {len(session.takes)} takes")
        source = os.path.basename(self.take) if self.take else "the devices"
        self.report({"INFO"}, f"Streamed {source} onto '{obj.name}': {len(session.takes)} takes recorded"
                              + (f" ({session.takes[0]} ... {session.takes[-1]})" if session.takes else ""))
        return {"FINISHED"}

    def _performer_path(self, context):
        settings = context.scene.demoblend_capture
        return capture.performer_file_path(settings) if settings.save_performer_file else None

    def invoke(self, context, _event):
        if self.take or bpy.app.background:
            return self.execute(context)  # no event loop to be modal in: run bounded and blocking
        obj = bone_map.target_armature(context)
        try:
            session = capture.session_from_settings(context, obj)
            session.start()
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        wm = context.window_manager
        self._session = session
        self._timer = wm.event_timer_add(TIMER_STEP_S, window=context.window)
        wm.modal_handler_add(self)
        self.report({"INFO"}, f"Streaming onto '{obj.name}' (Esc stops)")
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        session = self._session
        what = classify_event(event)
        if what == "UNDO":
            self.report({"WARNING"}, UNDO_REFUSED)
            return {"RUNNING_MODAL"}  # swallowed: Blender's undo never sees it
        if what == "STOP":
            session.stop("Esc")
        elif what == "TIMER":
            try:
                session.pump()
                if session.all_ended:
                    session.stop("every source ended")  # a replayed take ran out
            except Exception as exc:  # noqa: BLE001 - a bug in one tick must not leave devices open
                session.stop("error", write=True)
                self._finish(context)
                return report_exception(self, exc)
            self._redraw(context)
        _report_messages(self, session.pop_messages())
        if not session.running:
            self._finish(context)
            return {"FINISHED"} if session.takes else {"CANCELLED"}
        return {"PASS_THROUGH"} if what == "PASS" else {"RUNNING_MODAL"}

    def _redraw(self, context):
        """The viewports show the new pose every tick; the sidebar (source status, takes)
        only when the session refreshed it, not at the timer's rate."""
        serial = self._session.status_serial
        sidebar = serial != getattr(self, "_drawn_status", None)
        self._drawn_status = serial
        for area in context.screen.areas if context.screen else ():
            if area.type == "VIEW_3D":
                for region in area.regions:
                    if region.type == "WINDOW" or (sidebar and region.type == "UI"):
                        region.tag_redraw()

    def _finish(self, context):
        timer = getattr(self, "_timer", None)
        if timer is not None:
            context.window_manager.event_timer_remove(timer)
            self._timer = None
        # each recorded take pushed its own undo step as it was written

    def cancel(self, context):
        self._session.stop("cancelled")
        self._finish(context)


class DEMOBLEND_OT_stream_stop(bpy.types.Operator):
    """Stop the running stream (a recording in progress is written first)"""

    bl_idname = "demoblend.stream_stop"
    bl_label = "Stop Stream"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        if capture.active_session() is None:
            cls.poll_message_set("No stream is running")
            return False
        return True

    def execute(self, context):
        session = capture.active_session()
        session.stop("stopped from the panel")
        _report_messages(self, session.pop_messages())
        return {"FINISHED"}


class DEMOBLEND_OT_record(bpy.types.Operator):
    """Start or stop recording a take from the running stream (every device sample; one Action at stop)"""

    bl_idname = "demoblend.record"
    bl_label = "Record"
    bl_options = {"REGISTER"}

    mode: bpy.props.EnumProperty(
        name="Mode",
        items=(("TOGGLE", "Toggle", "Start when idle, stop when recording"),
               ("START", "Start", "Start recording"),
               ("STOP", "Stop", "Stop recording and write the take")),
        default="TOGGLE")

    @classmethod
    def poll(cls, context):
        session = capture.active_session()
        if session is None:
            cls.poll_message_set("Start the stream first")
            return False
        if session.mapping.calibration is None and session.recording is None:
            cls.poll_message_set("Calibrate first (T-pose, then Calibrate or the controller's Home)")
            return False
        return True

    def execute(self, context):
        session = capture.active_session()
        recording = session.is_recording
        try:
            if self.mode == "STOP" or (self.mode == "TOGGLE" and recording):
                done = session.stop_recording(reason="stopped by the user")  # written once its data is in
            else:
                done = session.start_recording(by="the user")
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        messages = session.pop_messages()
        _report_messages(self, messages)
        if not done:
            if not any(level == "ERROR" for level, _ in messages):
                self.report({"WARNING"}, "Nothing to do: " + ("not recording" if self.mode == "STOP" else "already recording"))
            return {"CANCELLED"}
        return {"FINISHED"}


class DEMOBLEND_OT_calibrate(bpy.types.Operator):
    """Calibrate the character to the performer from a T-pose: live (after a countdown) or from a take file's T-pose"""

    bl_idname = "demoblend.calibrate"
    bl_label = "Calibrate T-Pose"
    bl_options = {"REGISTER", "UNDO"}

    take: bpy.props.StringProperty(
        name="Take File", description="Calibrate from this take's T-pose (before its first A press)",
        subtype="FILE_PATH")
    countdown: bpy.props.IntProperty(
        name="Countdown", description="Seconds to get into the T-pose (-1: the scene's setting)",
        default=-1, min=-1, soft_max=10)

    @classmethod
    def poll(cls, context):
        return _character(cls, context) is not None

    def execute(self, context):
        obj = bone_map.target_armature(context)
        settings = context.scene.demoblend_capture
        performer_path = capture.performer_file_path(settings) if settings.save_performer_file else None
        try:
            if self.take:
                calibration, path = capture.calibrate_take_file(obj, bpy.path.abspath(self.take), performer_path,
                                                                settings.performer)
                self.report({"INFO"}, f"Calibrated '{obj.name}' from {os.path.basename(self.take)}"
                                      + (f"; performer file {path}" if path else ""))
                return {"FINISHED"}
            session = capture.active_session()
            if session is None:
                self.report({"ERROR"}, "Start the stream (or give a take file) to calibrate from the trackers")
                return {"CANCELLED"}
            result = session.request_calibration(window=capture.NOW_WINDOW, origin="the Calibrate button")
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        messages = session.pop_messages()
        _report_messages(self, messages)
        return {"FINISHED"} if result and not any(m[0] == "ERROR" for m in messages) else {"CANCELLED"}

    def invoke(self, context, _event):
        countdown = self.countdown if self.countdown >= 0 else context.scene.demoblend_capture.countdown
        if self.take or bpy.app.background or countdown <= 0 or capture.active_session() is None:
            return self.execute(context)
        self._left = float(countdown)
        self._timer = context.window_manager.event_timer_add(0.1, window=context.window)
        context.window_manager.modal_handler_add(self)
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC" and event.value == "PRESS":
            self._end(context)
            self.report({"INFO"}, "Calibration cancelled")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        self._left -= 0.1
        session = capture.active_session()
        if session is None:
            self._end(context)
            self.report({"ERROR"}, "The stream stopped during the countdown")
            return {"CANCELLED"}
        if self._left > 1e-6:
            if context.area:
                context.area.header_text_set(f"T-pose in {math.ceil(self._left - 1e-6)} s ...")
            return {"RUNNING_MODAL"}
        self._end(context)
        # the stream's next pumps finish it once the half second after now has arrived
        session.request_calibration(window=capture.COUNTDOWN_WINDOW, origin="the Calibrate countdown")
        self.report({"INFO"}, "Hold the T-pose ...")
        return {"FINISHED"}

    def _end(self, context):
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        if context.area:
            context.area.header_text_set(None)

    def cancel(self, context):
        # Blender ends the countdown (a file load, the window closing): its timer goes with it
        self._end(context)


class DEMOBLEND_OT_glove_calibrate(bpy.types.Operator):
    """Capture the performer's open hand or fist from the streaming data glove; with both, the fingers follow it"""

    bl_idname = "demoblend.glove_calibrate"
    bl_label = "Calibrate Glove"
    bl_options = {"REGISTER", "UNDO"}

    pose: bpy.props.EnumProperty(
        name="Hand Pose",
        description="Which hand pose the performer holds now",
        items=(("OPEN", "Open Hand", "The hand open and relaxed, fingers straight: every finger's 0"),
               ("FIST", "Fist", "The hand closed in a fist: every finger's 1")),
        default="OPEN")

    @classmethod
    def description(cls, _context, properties):
        return ("Capture the open hand (fingers straight) from the streaming glove" if properties.pose == "OPEN"
                else "Capture the fist from the streaming glove")

    @classmethod
    def poll(cls, context):
        session = capture.active_session()
        if session is None:
            cls.poll_message_set("Start the stream (with a data glove) first")
            return False
        if not session.glove_inputs():
            cls.poll_message_set("The running stream has no data glove to calibrate (5DT or CSV, Devices panel)")
            return False
        return True

    def execute(self, context):
        session = capture.active_session()
        try:
            session.calibrate_glove(self.pose)
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        _report_messages(self, session.pop_messages())
        return {"FINISHED"}


class DEMOBLEND_OT_calibration_load(bpy.types.Operator):
    """Load a performer calibration file onto the character (re-measured for this rig when it was made for another)"""

    bl_idname = "demoblend.calibration_load"
    bl_label = "Load Calibration"
    bl_options = {"REGISTER", "UNDO"}

    filepath: bpy.props.StringProperty(name="File", subtype="FILE_PATH")
    filter_glob: bpy.props.StringProperty(default="*.json", options={"HIDDEN"})

    @classmethod
    def poll(cls, context):
        return _character(cls, context) is not None

    def invoke(self, context, _event):
        if not self.filepath:
            self.filepath = str(capture.user_directory("performers")) + os.sep
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        obj = bone_map.target_armature(context)
        try:
            how = capture.load_calibration_file(obj, bpy.path.abspath(self.filepath))
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        self.report({"INFO"}, f"Loaded {os.path.basename(self.filepath)} onto '{obj.name}' ({how})")
        return {"FINISHED"}


classes = (
    DEMOBLEND_OT_stream,
    DEMOBLEND_OT_stream_stop,
    DEMOBLEND_OT_record,
    DEMOBLEND_OT_calibrate,
    DEMOBLEND_OT_glove_calibrate,
    DEMOBLEND_OT_calibration_load,
)
register, unregister = bpy.utils.register_classes_factory(classes)
