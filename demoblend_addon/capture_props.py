"""Saved capture data: the device set-up of a scene and the calibration of an armature.

``Scene.demoblend_capture`` holds which devices a scene streams from and how (ports,
addresses, body-part mappings, take folder, options): it is project configuration, saved
with the .blend. ``Armature.demoblend_calibration`` holds the T-pose calibration the rig
was last calibrated with and the data gloves' open-hand / fist readings (JSON), so a
reloaded file streams and re-solves takes without calibrating again. What a running stream knows (sources, status, the recording) is never
stored here: it lives in `capture.session.LiveSession`.
"""

import bpy

from .devices import vmc

_GLOVE_PROTOCOLS = (
    ("5DT", "5DT Data Glove", "5DT Data Glove 5 (serial protocol with A/G/D commands)"),
    ("CSV", "CSV Flex Glove", "A DIY flex-sensor glove printing comma-separated values per line"),
)
_SIDES = (("R", "Right", "The right hand"), ("L", "Left", "The left hand"))
_POSITION_PARTS = (
    ("NONE", "None", "The vest alone: the root stays where the rig stands"),
    ("head", "Head", "A head tracker (VMC/VRPN) places the root"),
    ("spine", "Spine", "A spine tracker (VMC/VRPN) places the root"),
)

# What an arm the vest has no sensors for does (mapping_adapter.UNTRACKED_ARM_MODES).
_UNTRACKED_ARMS = (
    ("RELAXED", "Relaxed", "Hang beside the body, the elbow a little bent"),
    ("REST", "Rest Pose", "Keep the rig's rest pose (a T-pose rig holds its arm out)"),
    ("HOLD", "Hold", "Keep the pose the arm had when the stream started"),
)


class DemoBlendCaptureSettings(bpy.types.PropertyGroup):
    # -- replay ------------------------------------------------------------------------
    use_replay: bpy.props.BoolProperty(
        name="Replay Take", description="Stream a recorded take file as if its devices were live")
    replay_path: bpy.props.StringProperty(
        name="Take File", description="The take file (.dbtake) to replay", subtype="FILE_PATH")
    replay_speed: bpy.props.FloatProperty(
        name="Speed", description="Playback rate of the take (1 = real time; 0 = as fast as possible)",
        default=1.0, min=0.0, soft_max=4.0)
    replay_loop: bpy.props.BoolProperty(name="Loop", description="Start the take over at its end")
    # -- VMC (OSC over UDP) --------------------------------------------------------------
    use_vmc: bpy.props.BoolProperty(
        name="VMC", description="Receive VMC (OSC/UDP) from SlimeVR, VirtualMotionCapture or VSeeFace")
    vmc_address: bpy.props.StringProperty(
        name="Listen Address",
        description="Address to listen on (127.0.0.1: this computer only; 0.0.0.0: the whole network)",
        default=vmc.DEFAULT_ADDRESS)
    vmc_port: bpy.props.IntProperty(
        name="Port", description="UDP port the sender streams to", default=vmc.DEFAULT_PORT, min=0, max=65535)
    vmc_mapping: bpy.props.StringProperty(
        name="Body Parts",
        description="Sender names to body parts, e.g. 'tracker:LHR-1=hand.R, hmd:*=head' "
                    "(empty: the humanoid bones Hips, Head, LeftHand, RightHand)")
    # -- VRPN ----------------------------------------------------------------------------
    use_vrpn: bpy.props.BoolProperty(name="VRPN", description="Receive a VRPN tracker (OptiTrack, Vicon, ...)")
    vrpn_device: bpy.props.StringProperty(
        name="Device", description="VRPN tracker name and server, 'Tracker0@host[:port]'",
        default="Tracker0@127.0.0.1")
    vrpn_sensor_map: bpy.props.StringProperty(
        name="Sensors", description="Sensor numbers to body parts, e.g. '0=spine, 1=head, 2=hand.L, 3=hand.R'",
        default="0=spine, 1=head, 2=hand.L, 3=hand.R")
    # -- serial devices ------------------------------------------------------------------
    use_vest: bpy.props.BoolProperty(name="IMU Vest", description="An MDV1 IMU vest on a serial port")
    vest_port: bpy.props.StringProperty(
        name="Port", description="Serial port of the vest (COM3, /dev/ttyUSB0, /dev/serial/by-id/...)")
    vest_position_part: bpy.props.EnumProperty(
        name="Position Tracker", description="Which position tracker, if any, places the vest's root",
        items=_POSITION_PARTS, default="NONE")
    vest_untracked_arms: bpy.props.EnumProperty(
        name="Untracked Arm", description="What an arm without vest sensors does",
        items=_UNTRACKED_ARMS, default="RELAXED")
    use_glove: bpy.props.BoolProperty(name="Data Glove", description="A data glove on a serial port")
    glove_port: bpy.props.StringProperty(name="Port", description="Serial port of the glove")
    glove_protocol: bpy.props.EnumProperty(name="Protocol", items=_GLOVE_PROTOCOLS, default="5DT")
    glove_hand: bpy.props.EnumProperty(name="Hand", items=_SIDES, default="R")
    use_imu: bpy.props.BoolProperty(name="BNO08x IMU", description="A BNO08x IMU in UART-RVC mode")
    imu_port: bpy.props.StringProperty(name="Port", description="Serial port of the IMU")
    imu_channel: bpy.props.StringProperty(
        name="Body Part", description="The body part the IMU is worn on", default="head")
    use_wiimote: bpy.props.BoolProperty(
        name="WiiMote", description="A WiiMote controller: A records, B marks the stroke, Home calibrates")
    # -- session options -----------------------------------------------------------------
    hide_deforming_meshes: bpy.props.BoolProperty(
        name="Hide Deforming Meshes",
        description="Hide the meshes the character deforms while streaming (much cheaper pose updates); "
                    "they come back when the stream stops",
        default=False)
    save_raw_takes: bpy.props.BoolProperty(
        name="Keep Raw Takes",
        description="Write every device sample of a live session to a take file, to replay or re-solve later",
        default=True)
    take_directory: bpy.props.StringProperty(
        name="Take Folder",
        description="Folder for raw take files (empty: the extension's user folder)", subtype="DIR_PATH")
    take_prefix: bpy.props.StringProperty(
        name="Take Name", description="Recorded Actions are named '<name> 001', '<name> 002', ...",
        default="Take")
    performer: bpy.props.StringProperty(
        name="Performer", description="Who wears the trackers (names the performer calibration file)",
        default="performer")
    save_performer_file: bpy.props.BoolProperty(
        name="Save Performer File",
        description="Write each calibration to a performer file too, to reload it later or on another rig",
        default=True)
    calibration_directory: bpy.props.StringProperty(
        name="Calibration Folder",
        description="Folder for performer calibration files (empty: the extension's user folder)",
        subtype="DIR_PATH")
    countdown: bpy.props.IntProperty(
        name="Countdown", description="Seconds to get into the T-pose before the calibration captures it",
        default=3, min=0, soft_max=10)


class DemoBlendCalibrationStore(bpy.types.PropertyGroup):
    data: bpy.props.StringProperty(
        name="Calibration", description="The T-pose calibration of this rig (JSON)")
    kind: bpy.props.EnumProperty(
        name="Kind", items=(("TRACKERS", "Trackers", "Spine, head and hand trackers"),
                            ("VEST", "IMU Vest", "The vest's segment orientations")),
        default="TRACKERS")
    tpose: bpy.props.StringProperty(
        name="T-Pose", description="The averaged tracker samples the calibration was measured from (JSON)")
    origin: bpy.props.StringProperty(name="From", description="What the calibration was measured from")
    performer: bpy.props.StringProperty(name="Performer", description="Who was calibrated")
    filepath: bpy.props.StringProperty(
        name="Performer File", description="The performer calibration file written with it", subtype="FILE_PATH")
    created: bpy.props.StringProperty(name="Created", description="When it was measured (UTC)")
    glove: bpy.props.StringProperty(
        name="Glove", description="The data gloves' open-hand and fist readings per glove channel (JSON)")


classes = (DemoBlendCaptureSettings, DemoBlendCalibrationStore)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.Scene.demoblend_capture = bpy.props.PointerProperty(type=DemoBlendCaptureSettings)
    bpy.types.Armature.demoblend_calibration = bpy.props.PointerProperty(type=DemoBlendCalibrationStore)


def unregister():
    del bpy.types.Armature.demoblend_calibration
    del bpy.types.Scene.demoblend_capture
    _unregister_classes()
