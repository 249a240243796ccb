"""VMC protocol receiver (OSC over UDP): SlimeVR, VirtualMotionCapture, VSeeFace.

Messages read (protocol.vmc.info): ``/VMC/Ext/Bone/Pos`` (name + local pose),
``/VMC/Ext/Root/Pos`` (name + pose, v2.1 extra scale/offset floats tolerated),
``/VMC/Ext/Tra/Pos``, ``/VMC/Ext/Hmd/Pos``, ``/VMC/Ext/Con/Pos`` (serial + world pose of a
tracker, headset, controller), ``/VMC/Ext/OK`` (loaded, calibration state/mode, tracking
status) and ``/VMC/Ext/T`` (the sender's clock, seconds). Everything else is counted as
ignored; undecodable packets are counted as malformed.

Frames. VMC uses Unity's frame: left-handed, X right, Y up, Z forward, quaternions
``(x, y, z, w)``; a Unity humanoid faces +Z. Blender is right-handed, Z up, and a character
faces -Y (its right hand on -X). The conversion is the reflection

    M = [[-1, 0, 0], [0, 0, -1], [0, 1, 0]]     blender = M @ unity
    position:    (bx, by, bz) = (-ux, -uz, uy)
    quaternion:  (bw, bx, by, bz) = (uw, ux, uz, -uy)

M maps Unity right (+X) to Blender -X, Unity forward (+Z) to Blender -Y and Unity up (+Y) to
Blender +Z, so an avatar from Unity faces -Y in Blender, as the UniVRM exporter plus
Blender's glTF importer (and VRM add-ons) place it. det M = -1: this is what turns
left-handed coordinates into right-handed ones. A rotation matrix maps as R' = M R M^T; for a
quaternion the rotation axis is a pseudo-vector, so under a reflection it maps as
axis' = det(M) * M @ axis = -M @ axis, while w (the cosine of half the angle) is kept:
-M @ (ux, uy, uz) = (ux, uz, -uy). The tests check this against R' = M R M^T numerically.

Bones. ``Bone/Pos`` poses are *local* (relative to the parent bone, as Unity's
``localPosition``/``localRotation``). With ``bone_space="world"`` (the default) the receiver
chains them through Unity's humanoid hierarchy (``Root/Pos`` at the top) and publishes world
poses, which is what the tracker mapping downstream expects; ``bone_space="local"``
publishes the local poses as sent (converted to Blender's axes all the same).

Channels. ``mapping`` maps a device serial or a bone name to a body part (``"spine"``,
``"head"``, ``"hand.L"``, ``"hand.R"``, ...). Keys may be a bare name (``"LHR-12AB34CD"``,
``"Head"``) or carry the kind prefix the unmapped channels use -- ``bone:``, ``root:``,
``tracker:``, ``hmd:``, ``controller:`` -- and may use shell wildcards (``"hmd:*"``).
Unmapped names are published under their prefixed name (``"tracker:LHR-12AB34CD"``), so
every sample is recorded and the UI can list what was seen (``VMCSource.seen_names``).
"""

from __future__ import annotations

import collections
import fnmatch
import logging
import socket
import threading
import time
import types
from dataclasses import dataclass, field
from typing import Any, Mapping

from ._quat import quat_multiply, quat_rotate
from .checks import pose_problem, usable_device_time
from .device_clock import DeviceClock
from .osc import OscMessage, parse_packet
from .sample import FLAG_UNTRACKED, Kind, Sample
from .source import FatalSourceError, ThreadedSource

log = logging.getLogger(__name__)

DEFAULT_PORT = 39539
DEFAULT_ADDRESS = "127.0.0.1"

#: Unity HumanBodyBones names of the body parts the paper tracks (see DESIGN.md §4)
DEFAULT_MAPPING: dict[str, str] = {
    "bone:Hips": "spine",
    "bone:Head": "head",
    "bone:LeftHand": "hand.L",
    "bone:RightHand": "hand.R",
    "bone:LeftUpperArm": "upper_arm.L",
    "bone:RightUpperArm": "upper_arm.R",
    "bone:LeftLowerArm": "forearm.L",
    "bone:RightLowerArm": "forearm.R",
}

_DEVICE_PREFIXES = {
    "/VMC/Ext/Tra/Pos": "tracker",
    "/VMC/Ext/Hmd/Pos": "hmd",
    "/VMC/Ext/Con/Pos": "controller",
}

# Unity humanoid hierarchy: bone -> candidate parents, nearest first (optional bones such as
# UpperChest, Neck or the shoulders may be missing from a rig; the first one seen is used).
_TORSO = ["UpperChest", "Chest", "Spine", "Hips"]
_PARENTS: dict[str, list[str]] = {
    "Hips": [],
    "Spine": ["Hips"],
    "Chest": ["Spine", "Hips"],
    "UpperChest": ["Chest", "Spine", "Hips"],
    "Neck": list(_TORSO),
    "Head": ["Neck", *_TORSO],
    "LeftEye": ["Head"], "RightEye": ["Head"], "Jaw": ["Head"],
}
for _side in ("Left", "Right"):
    _PARENTS[f"{_side}UpperLeg"] = ["Hips"]
    _PARENTS[f"{_side}LowerLeg"] = [f"{_side}UpperLeg"]
    _PARENTS[f"{_side}Foot"] = [f"{_side}LowerLeg"]
    _PARENTS[f"{_side}Toes"] = [f"{_side}Foot"]
    _PARENTS[f"{_side}Shoulder"] = list(_TORSO)
    _PARENTS[f"{_side}UpperArm"] = [f"{_side}Shoulder", *_TORSO]
    _PARENTS[f"{_side}LowerArm"] = [f"{_side}UpperArm"]
    _PARENTS[f"{_side}Hand"] = [f"{_side}LowerArm"]
    for _finger in ("Thumb", "Index", "Middle", "Ring", "Little"):
        _PARENTS[f"{_side}{_finger}Proximal"] = [f"{_side}Hand"]
        _PARENTS[f"{_side}{_finger}Intermediate"] = [f"{_side}{_finger}Proximal"]
        _PARENTS[f"{_side}{_finger}Distal"] = [f"{_side}{_finger}Intermediate"]


# ----- frame conversion ----------------------------------------------------------------
def unity_to_blender_position(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Unity (left-handed, Y up) position -> Blender (right-handed, Z up)."""
    return (-x + 0.0, -z + 0.0, y)  # + 0.0 turns -0.0 into 0.0


def unity_to_blender_quaternion(x: float, y: float, z: float, w: float) -> tuple[float, float, float, float]:
    """Unity quaternion (x, y, z, w) -> Blender quaternion (w, x, y, z); see the module docstring."""
    return (w, x, z, -y + 0.0)


def _unity_pose_to_blender(pos: tuple, quat: tuple) -> tuple:
    """A Unity pose, quaternion (x, y, z, w) as sent, as Blender (px, py, pz, qw, qx, qy, qz)."""
    return unity_to_blender_position(*pos) + unity_to_blender_quaternion(*quat)


def _unity_wxyz_pose_to_blender(pos: tuple, quat: tuple) -> tuple:
    """The same for a Unity-axes quaternion already in (w, x, y, z) order (world chaining)."""
    w, x, y, z = quat
    return unity_to_blender_position(*pos) + unity_to_blender_quaternion(x, y, z, w)


@dataclass(frozen=True)
class _MappingState:
    """A mapping and the name cache computed from it: swapped together in one assignment,
    so a reader thread never caches a name under a mapping that was already replaced."""

    mapping: Mapping[str, str]
    cache: collections.OrderedDict = field(default_factory=collections.OrderedDict)


class VmcDecoder:
    """Turns VMC packets into Samples; pure (no I/O), keeps the little state VMC needs:
    the bones' last local poses (for world chaining), the /OK status, name mapping cache.

    Names come from the network, so everything kept per name is bounded: the channel cache
    is an LRU of ``max_names`` entries, ``seen_names`` and the bones chained for world poses
    stop growing at ``max_names`` (what is refused is counted in ``names_refused``).
    """

    max_names = 1024

    def __init__(self, source: str = "vmc", mapping: Mapping[str, str] | None = None,
                 bone_space: str = "world", clock: DeviceClock | None = None) -> None:
        if bone_space not in ("world", "local"):
            raise ValueError(f"bone_space must be 'world' or 'local', not {bone_space!r}")
        self.source = source
        self._mapping_state = _MappingState(
            types.MappingProxyType(dict(DEFAULT_MAPPING if mapping is None else mapping)))
        self.bone_space = bone_space
        self.clock = clock
        self.malformed = 0
        self.ignored = 0
        self.packets = 0
        self.names_refused = 0  # names not remembered (seen_names or bones) because the cap was reached
        #: bone/root poses with unusable values (NaN, inf, absurd, zero quaternion) not used
        #: for chaining; their samples still go out with the values as sent, and the source
        #: (``Source._publish``) refuses them, counts them and flags the channel untracked
        self.poses_refused = 0
        self.status: dict[str, int] = {}
        self._seen_lock = threading.Lock()
        self._seen_names: set[str] = set()
        # bone -> (unity pos, unity-axes quat in (w, x, y, z) order, for `_quat`)
        self._local: dict[str, tuple[tuple, tuple]] = {}
        self._root: tuple[tuple, tuple] = ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))

    @property
    def mapping(self) -> Mapping[str, str]:
        """The current name -> body part mapping (read-only; change it with set_mapping)."""
        return self._mapping_state.mapping

    @property
    def seen_names(self) -> frozenset[str]:
        """Every prefixed name seen (up to ``max_names``), for the UI's mapping list."""
        with self._seen_lock:
            return frozenset(self._seen_names)

    def channel_for(self, prefixed: str) -> str:
        """The body part a ``kind:name`` maps to, or the prefixed name itself."""
        state = self._mapping_state  # read once: a concurrent set_mapping swaps in a new pair
        cache = state.cache
        channel = cache.get(prefixed)
        if channel is not None:
            cache.move_to_end(prefixed)
            return channel
        bare = prefixed.split(":", 1)[1]
        mapping = state.mapping
        channel = mapping.get(bare) or mapping.get(prefixed)
        if channel is None:
            for pattern, part in mapping.items():
                if any(ch in pattern for ch in "*?[") and (
                        fnmatch.fnmatchcase(prefixed, pattern) or fnmatch.fnmatchcase(bare, pattern)):
                    channel = part
                    break
        channel = channel or prefixed
        if len(cache) >= self.max_names:
            cache.popitem(last=False)
        cache[prefixed] = channel
        self._note_seen(prefixed)
        return channel

    def _note_seen(self, prefixed: str) -> None:
        with self._seen_lock:
            if prefixed in self._seen_names:
                return
            if len(self._seen_names) >= self.max_names:
                self.names_refused += 1
                if self.names_refused == 1:
                    log.warning("%s: more than %d distinct VMC names; further new names are not listed "
                                "(counted in names_refused)", self.source, self.max_names)
                return
            self._seen_names.add(prefixed)

    def set_mapping(self, mapping: Mapping[str, str]) -> None:
        """Replace the mapping (any thread): the mapping and an empty cache in one assignment."""
        self._mapping_state = _MappingState(types.MappingProxyType(dict(mapping)))

    def decode(self, data: bytes, t_host_ns: int) -> list[Sample]:
        """Samples of one UDP datagram. Bad packets and messages are counted, never raised.

        Status and time come first: a ``/VMC/Ext/OK`` or ``/VMC/Ext/T`` anywhere in the
        datagram (a bundle) applies to every pose of that datagram. A pose with unusable
        values is never stored for chaining (``poses_refused``): its sample carries the
        values as sent, for the source to refuse and flag (see :mod:`.checks`)."""
        self.packets += 1
        messages, malformed = parse_packet(data)
        self.malformed += malformed
        t_device = None
        for message in messages:
            address = message.address
            if address == "/VMC/Ext/T":
                args = message.args
                if args and isinstance(args[0], float) and usable_device_time(args[0]):
                    t_device = args[0]
                else:  # NaN, inf or absurd: the poses keep the host's arrival time
                    self.malformed += 1
            elif address == "/VMC/Ext/OK":
                self._status(message)
        if t_device is not None and self.clock is not None:
            t_host_ns = self.clock.to_host_ns(t_device, t_host_ns)
        flags = FLAG_UNTRACKED if self.status.get("tracking", 1) == 0 else 0
        out: list[Sample] = []
        bones: list[str] = []
        for message in messages:
            address = message.address
            if address == "/VMC/Ext/Bone/Pos":
                pose = self._pose_args(message)
                if pose is None:
                    continue
                name, pos, quat = pose
                if name not in self._local and len(self._local) >= self.max_names:
                    self.names_refused += 1  # a sender cycling bone names: do not chain them all
                    continue
                if self.bone_space == "world" and pose_problem(pos, quat) is None:
                    self._local[name] = (pos, (quat[3], quat[0], quat[1], quat[2]))
                    bones.append(name)
                    continue
                if self.bone_space == "world":
                    self.poses_refused += 1
                out.append(self._sample("bone:" + name, t_host_ns, t_device, _unity_pose_to_blender(pos, quat),
                                        flags))
            elif address in _DEVICE_PREFIXES:
                pose = self._pose_args(message)
                if pose is None:
                    continue
                name, pos, quat = pose
                out.append(self._sample(f"{_DEVICE_PREFIXES[address]}:{name}", t_host_ns, t_device,
                                        _unity_pose_to_blender(pos, quat), flags))
            elif address == "/VMC/Ext/Root/Pos":
                pose = self._pose_args(message)  # v2.1 adds scale and offset floats: ignored
                if pose is None:
                    continue
                name, pos, quat = pose
                if pose_problem(pos, quat) is None:
                    self._root = (pos, (quat[3], quat[0], quat[1], quat[2]))
                else:
                    self.poses_refused += 1
                out.append(self._sample("root:" + name, t_host_ns, t_device, _unity_pose_to_blender(pos, quat),
                                        flags))
            elif address == "/VMC/Ext/OK" or address == "/VMC/Ext/T":
                pass
            else:
                self.ignored += 1
        if bones:
            world = self._world_poses()
            for name in bones:
                pos, quat = world[name]
                out.append(self._sample("bone:" + name, t_host_ns, t_device,
                                        _unity_wxyz_pose_to_blender(pos, quat), flags))
        return out

    def _sample(self, prefixed: str, t_host_ns: int, t_device: float | None, data: tuple, flags: int) -> Sample:
        return Sample(self.source, self.channel_for(prefixed), t_host_ns, t_device, None, Kind.POSE, data, flags)

    def _pose_args(self, message: OscMessage) -> tuple[str, tuple, tuple] | None:
        args = message.args
        if len(args) < 8 or not isinstance(args[0], str) or not all(isinstance(a, float) for a in args[1:8]):
            self.malformed += 1
            return None
        return args[0], args[1:4], args[4:8]

    def _status(self, message: OscMessage) -> None:
        args = message.args
        if not args or not all(isinstance(a, int) for a in args):
            self.malformed += 1
            return
        for key, value in zip(("loaded", "calibration_state", "calibration_mode", "tracking"), args):
            self.status[key] = value

    def _world_poses(self) -> dict[str, tuple[tuple, tuple]]:
        """Chain every known bone's local pose up to the root (Unity space)."""
        world: dict[str, tuple[tuple, tuple]] = {}
        local = self._local

        def resolve(name: str) -> tuple[tuple, tuple]:
            done = world.get(name)
            if done is not None:
                return done
            parent_pose = self._root
            for parent in _PARENTS.get(name, ()):
                if parent in local:
                    parent_pose = resolve(parent)
                    break
            ppos, pquat = parent_pose
            lpos, lquat = local[name]
            offset = quat_rotate(pquat, lpos)
            result = ((ppos[0] + offset[0], ppos[1] + offset[1], ppos[2] + offset[2]), quat_multiply(pquat, lquat))
            world[name] = result
            return result

        for name in list(local):
            resolve(name)
        return world


def parse_vmc_packet(data: bytes, t_host_ns: int = 0, source: str = "vmc",
                     mapping: Mapping[str, str] | None = None) -> list[Sample]:
    """Stateless convenience: the samples of one VMC datagram (bones as local poses)."""
    return VmcDecoder(source, mapping, bone_space="local").decode(data, t_host_ns)


class VMCSource(ThreadedSource):
    """Receives VMC over UDP (default 127.0.0.1:39539) in its own thread."""

    source_type = "vmc"
    expected_period_s = 1 / 30   # senders run at 30-120 Hz: STALE after 100 ms of silence
    read_timeout_s = 0.05
    max_datagram = 65536
    max_senders = 16

    def __init__(self, name: str = "vmc", *, address: str = DEFAULT_ADDRESS, port: int = DEFAULT_PORT,
                 mapping: Mapping[str, str] | None = None, bone_space: str = "world",
                 use_device_clock: bool = True) -> None:
        super().__init__(name)
        self.address = address
        self.port = port
        self.decoder = VmcDecoder(name, mapping, bone_space, None)
        self.use_device_clock = use_device_clock
        # one clock per sender: two apps streaming to one port have unrelated clocks; an LRU
        # of max_senders, so datagrams from ever-new addresses cannot grow it without bound
        self._clocks: collections.OrderedDict[Any, DeviceClock] = collections.OrderedDict()
        self.senders_evicted = 0
        self._socket: socket.socket | None = None

    def settings(self) -> dict[str, Any]:
        return {"address": self.address, "port": self.port, "mapping": dict(self.decoder.mapping),
                "bone_space": self.decoder.bone_space, "use_device_clock": self.use_device_clock}

    @property
    def seen_names(self) -> set[str]:
        return set(self.decoder.seen_names)

    @property
    def bound_port(self) -> int | None:
        """The port actually bound (useful with ``port=0``)."""
        sock = self._socket
        return sock.getsockname()[1] if sock is not None else None

    def set_mapping(self, mapping: Mapping[str, str]) -> None:
        self.decoder.set_mapping(mapping)

    def _connect(self) -> None:
        try:
            infos = socket.getaddrinfo(self.address, self.port, type=socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            raise FatalSourceError(f"VMC: cannot resolve listen address {self.address!r}: {exc}") from exc
        family, _, _, _, sockaddr = infos[0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            sock.bind(sockaddr)
        except OSError as exc:
            sock.close()
            raise OSError(exc.errno, f"VMC: cannot listen on {self.address}:{self.port}: {exc.strerror}") from exc
        self._socket = sock
        self._clocks.clear()
        if self.port == 0:
            self.port = sock.getsockname()[1]  # keep the same port across reconnects
        log.info("%s: listening on %s:%d", self.name, self.address, self.port)

    def _waiting_reason(self) -> str:
        return f"listening on {self.address}:{self.port}, no data yet"

    def _read(self, timeout_s: float) -> list[Sample]:
        sock = self._socket
        if sock is None:
            raise OSError("VMC socket is closed")
        sock.settimeout(timeout_s)
        try:
            data, sender = sock.recvfrom(self.max_datagram)
        except socket.timeout:
            return []
        samples = self._decode(data, sender)
        # take everything already waiting without blocking, so a burst is one publish
        sock.setblocking(False)
        try:
            for _ in range(256):
                try:
                    data, sender = sock.recvfrom(self.max_datagram)
                except (BlockingIOError, InterruptedError):
                    break
                samples.extend(self._decode(data, sender))
        finally:
            sock.setblocking(True)
        return samples

    def _decode(self, data: bytes, sender: Any = None) -> list[Sample]:
        t_host_ns = time.monotonic_ns()
        decoder = self.decoder
        if self.use_device_clock:
            clocks = self._clocks
            clock = clocks.get(sender)
            if clock is None:
                if len(clocks) >= self.max_senders:
                    clocks.popitem(last=False)
                    self.senders_evicted += 1
                clock = clocks[sender] = DeviceClock()
            else:
                clocks.move_to_end(sender)
            decoder.clock = clock
        before = decoder.malformed
        samples = decoder.decode(data, t_host_ns)
        self.stats.packets += 1
        self.stats.malformed += decoder.malformed - before
        return samples

    def _disconnect(self) -> None:
        sock, self._socket = self._socket, None
        if sock is not None:
            sock.close()
