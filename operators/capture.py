"""Operators of the live capture: stream (modal; execute runs a take file), record, calibrate (T-pose, glove)."""

import os
import time

import bpy

from ..demoblend_addon import bone_map, capture, commands, modal_runner
from ..demoblend_addon.clusters import takes as cluster_takes
from ..demoblend_addon.errors import report_exception
from ..demoblend_addon.mapping_adapter import tpose_check_messages
from ..demoblend_addon.modal_runner import report_messages
from .poll import character, running_stream


class DEMOBLEND_OT_stream(modal_runner.ModalJobOperator, bpy.types.Operator):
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
    cluster: bpy.props.StringProperty(
        name="Cluster",
        description="With a take file: the cluster its demonstrations become examples of (empty: the one named "
                    "after the take file, made when missing)")
    examples: bpy.props.BoolProperty(
        name="Examples", description="With a take file: each recorded demonstration becomes an example of a cluster",
        default=True)

    @classmethod
    def poll(cls, context):
        if character(cls, context) is None:
            return False
        if capture.active_session() is not None:
            cls.poll_message_set("A stream is already running (Esc or Stop ends it)")
            return False
        return True

    def execute(self, context):
        obj = bone_map.target_armature(context)
        if not self.take:  # the configured devices, for `duration` seconds (background mode, scripts)
            try:
                job = capture.StreamJob(capture.session_from_settings(context, obj, push_undo=False),
                                        duration_s=self.duration)
            except Exception as exc:  # noqa: BLE001 - report_exception tells domain errors from bugs
                return report_exception(self, exc)
            result = modal_runner.execute(self, context, job, report=False)
            if not job.started or job.aborted:
                return result  # the error is reported
            return self._summary(obj, job.session, "the devices")
        try:
            session = capture.run_take(
                context, obj, bpy.path.abspath(self.take), record=self.record, calibration=self.calibration,
                speed=self.speed or None, timeout_s=self.timeout, cluster=self.cluster, examples=self.examples,
                performer_path=capture.performer_file_path(context.scene.demoblend_capture),
                performer=context.scene.demoblend_capture.performer)
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        return self._summary(obj, session, os.path.basename(self.take))

    def _summary(self, obj, session, source):
        report_messages(self, [m for m in session.pop_messages() if m[0] != "INFO"])
        if session.takes:
            capture.push_undo_step(f"DemoBlend: {len(session.takes)} takes")
        filled = sorted({cluster for cluster, _action in cluster_takes.examples_added(session)})
        self.report({"INFO"}, f"Streamed {source} onto '{obj.name}': {len(session.takes)} takes recorded"
                              + (f" ({session.takes[0]} ... {session.takes[-1]})" if session.takes else "")
                              + (f", examples of {', '.join(repr(c) for c in filled)}" if filled else ""))
        return {"FINISHED"}

    def invoke(self, context, _event):
        if self.take or bpy.app.background:
            return self.execute(context)  # no event loop to be modal in: run bounded and blocking
        obj = bone_map.target_armature(context)
        try:
            job = capture.StreamJob(capture.session_from_settings(context, obj))
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        result = modal_runner.start_modal(self, context, job)
        if result == {"RUNNING_MODAL"}:
            self.report({"INFO"}, f"Streaming onto '{obj.name}' (Esc stops)")
        return result


class DEMOBLEND_OT_stream_stop(bpy.types.Operator):
    """Stop the running stream (a recording in progress is written first)"""

    bl_idname = "demoblend.stream_stop"
    bl_label = "Stop Stream"
    bl_options = {"REGISTER"}

    @classmethod
    def poll(cls, context):
        return running_stream(cls, "No stream is running") is not None

    def execute(self, context):
        session = capture.active_session()
        if bpy.app.background:  # no modal pumps the session here: whoever started it is this script
            session.stop("stopped from the panel")
        else:  # the stream's modal writes a take in progress, then ends the stream (no wait here)
            session.request_stop("stopped from the panel")
        report_messages(self, session.pop_messages())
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
        session = running_stream(cls)
        if session is None:
            return False
        if not session.is_calibrated and not session.is_recording:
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
        report_messages(self, messages)
        if not done:
            if not any(level == "ERROR" for level, _ in messages):
                self.report({"WARNING"}, "Nothing to do: " + ("not recording" if self.mode == "STOP" else "already recording"))
            return {"CANCELLED"}
        return {"FINISHED"}


class DEMOBLEND_OT_command_run(bpy.types.Operator):
    """Run a controller command (a row of the command table), as its button would: on the running stream, or the modeling tools without one"""

    bl_idname = "demoblend.command_run"
    bl_label = "Run Controller Command"
    bl_options = {"REGISTER"}

    name: bpy.props.StringProperty(
        name="Command", description="The command's name in the table: record_toggle, param_mark, calibrate, "
                                    "example_next, cluster_new, ...")

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            cls.poll_message_set("No scene")
            return False
        return True

    def execute(self, context):
        command = commands.COMMANDS.get(self.name)
        if command is None:
            self.report({"ERROR"}, f"No controller command '{self.name}' (there are: {', '.join(commands.COMMANDS)})")
            return {"CANCELLED"}
        session = capture.active_session()
        if session is None and command.needs_session:
            self.report({"ERROR"}, f"Start the stream first: '{self.name}' runs on the live stream")
            return {"CANCELLED"}
        t_ns = session.now_ns() if session is not None else time.monotonic_ns()
        try:
            done = commands.run_press(commands.key_press(session, self.name, t_ns))
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        if session is not None:
            report_messages(self, session.pop_messages())
        return {"FINISHED"} if done else {"CANCELLED"}


class DEMOBLEND_OT_calibrate(modal_runner.ModalJobOperator, bpy.types.Operator):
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
        return character(cls, context) is not None

    def execute(self, context):
        obj = bone_map.target_armature(context)
        settings = context.scene.demoblend_capture
        performer_path = capture.performer_file_path(settings)
        try:
            if self.take:
                calibration, path = capture.calibrate_take_file(obj, bpy.path.abspath(self.take), performer_path,
                                                                settings.performer)
                self.report({"INFO"}, f"Calibrated '{obj.name}' from {os.path.basename(self.take)}"
                                      + (f"; performer file {path}" if path else ""))
                report_messages(self, tpose_check_messages(calibration))
                return {"FINISHED"}
            session = capture.active_session()
            if session is None:
                self.report({"ERROR"}, "Start the stream (or give a take file) to calibrate from the trackers")
                return {"CANCELLED"}
            result = session.request_calibration(window=capture.NOW_WINDOW, origin="the Calibrate button")
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        messages = session.pop_messages()
        report_messages(self, messages)
        return {"FINISHED"} if result and not any(m[0] == "ERROR" for m in messages) else {"CANCELLED"}

    def invoke(self, context, _event):
        countdown = self.countdown if self.countdown >= 0 else context.scene.demoblend_capture.countdown
        if self.take or bpy.app.background or countdown <= 0 or capture.active_session() is None:
            return self.execute(context)
        # the stream's next pumps finish the calibration once the half second after it has arrived
        return modal_runner.start_modal(self, context, capture.CountdownJob(countdown))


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
        session = running_stream(cls, "Start the stream (with a data glove) first")
        if session is None:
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
        report_messages(self, session.pop_messages())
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
        return character(cls, context) is not None

    def invoke(self, context, _event):
        if not self.filepath:
            self.filepath = str(capture.user_directory("performers")) + os.sep
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        obj = bone_map.target_armature(context)
        try:
            how = capture.load_calibration(obj, bpy.path.abspath(self.filepath))
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        self.report({"INFO"}, f"Loaded {os.path.basename(self.filepath)} onto '{obj.name}' ({how})")
        return {"FINISHED"}


classes = (
    DEMOBLEND_OT_stream,
    DEMOBLEND_OT_stream_stop,
    DEMOBLEND_OT_record,
    DEMOBLEND_OT_command_run,
    DEMOBLEND_OT_calibrate,
    DEMOBLEND_OT_glove_calibrate,
    DEMOBLEND_OT_calibration_load,
)
register, unregister = bpy.utils.register_classes_factory(classes)
