"""The one record every device produces: a timestamped sample in Blender's frame.

Positions are metres, Z up, right-handed; quaternions are (w, x, y, z). Each source converts
its device's axes and quaternion order into this frame before it builds a Sample, so nothing
downstream knows which device a pose came from.
"""

from dataclasses import dataclass, field
from enum import Enum


class Kind(str, Enum):
    POSE = "pose"                # data: (px, py, pz, qw, qx, qy, qz)
    ORIENTATION = "orientation"  # data: (qw, qx, qy, qz)
    SCALARS = "scalars"          # data: tuple of floats (glove fingers, normalised 0..1 when calibrated)
    BUTTONS = "buttons"          # data: (state_bits, pressed_bits, released_bits)
    ACCEL = "accel"              # data: (ax, ay, az) in g


#: Kinds a live view may coalesce to the newest per channel. Everything else is an event.
POSE_LIKE_KINDS = frozenset({Kind.POSE, Kind.ORIENTATION, Kind.SCALARS, Kind.ACCEL})


# Sample.flags bits
FLAG_STALE = 1        # the source re-sent its last value after a timeout
FLAG_UNTRACKED = 2    # the device says the body is not tracked (occluded, no fix)
FLAG_UNCALIBRATED = 4  # values are raw device units (no calibration available yet)


@dataclass(frozen=True, slots=True)
class Sample:
    source: str          # the source's name, e.g. "vmc", "vrpn:Tracker0@localhost"
    channel: str         # body part or device channel: "hand.R", "buttons", "glove.R", ...
    t_host_ns: int       # time.monotonic_ns() when the frame completed (or mapped device time)
    t_device: float | None  # device clock in seconds, when the device has one
    seq: int | None      # device sequence number, when it has one
    kind: Kind
    data: tuple = field(default=())
    flags: int = 0
