"""Live following (paper §4, training phase): re-solve toward a moving Empty and pose the rig.

A `FollowSession` holds a cluster's TrainingSetup, the target and the last solution. Each
`update()` re-solves only when the target's world matrix changed, warm-started from the
previous solution (a few LM steps: well under a millisecond), and poses the armature --
the blended pose at the parameterization frame, or the whole blended motion played in a
loop. The armature's own Action is unassigned while following (its keys would override
the live pose) and given back at the end.

A target inside a mesh of the environment collection (closed meshes, tested by ray
parity on `mathutils.bvhtree` trees) is a contact: the status line says so and the WiiMote
of the running capture session, if one is connected, rumbles briefly -- the paper's
haptic feedback. The WiiMote's D-pad moves the followed target in the view plane and its
`1` button switches the D-pad's up/down between height and depth (`TARGET_COMMANDS`).

Tilt: `+` switches tilt steering on and off (`target_tilt_toggle`). While it is on, the
WiiMote's accelerometer samples (Kind.ACCEL, in g, from the running capture session) move
the target in the view plane at a rate proportional to the tilt beyond a dead zone (see
`tilt_rates`): roll (right side down) moves it right, pitch (the IR end up) moves it up
-- or away from the viewer while `1` has the up/down on depth. The samples are collected
as they arrive (a sink on the session's sources, in their reader thread) and applied in
`FollowSession.update()` on the main thread, integrated over their own timestamps, so the
distance does not depend on the timer's rate.

`FollowJob` runs a session on the house modal runner (`modal_runner.ModalJob`).
"""

import math
import threading
import time

import numpy as np

import bpy
from mathutils import Vector
from mathutils.bvhtree import BVHTree

from .. import commands, modal_runner
from ..devices.sample import FLAG_STALE, FLAG_UNTRACKED, Kind
from .bake import blended_motion
from .problem import training_setup

#: seconds the WiiMote rumbles when the target enters the environment
RUMBLE_S = 0.2
#: metres the target moves per D-pad press
NUDGE_M = 0.02
#: tilt (degrees from level, pitch or roll) below which the target does not move
TILT_DEAD_ZONE_DEG = 10.0
#: tilt at which the target moves at full rate (more tilt: no faster)
TILT_FULL_DEG = 45.0
#: metres per second at full tilt
TILT_SPEED_M_S = 0.3
#: a gap between two accelerometer samples longer than this counts as this long (a dropped
#: link must not throw the target across the room)
TILT_MAX_GAP_S = 0.1
# An accelerometer reading this far from 1 g is a shake or a swing, not a tilt: left out.
_TILT_G_RANGE = (0.5, 1.5)
# Samples kept between two updates at most (10 s of a 100 Hz WiiMote).
_TILT_PENDING_MAX = 1000
# Directions the ray-parity test casts along: skewed so rays rarely graze edges exactly.
_RAY = Vector((0.5773, 0.5774, 0.5773)).normalized()

# (cluster name, target name) -> the last SolveResult: warm start for the next execute()
_last_results = {}
# the running FollowSession (the WiiMote commands move its target)
_active = []


class EnvironmentProbe:
    """Which closed mesh of a collection (if any) contains a world point."""

    def __init__(self, collection, depsgraph):
        self.trees = []
        for obj in collection.all_objects if collection is not None else ():
            if obj.type == "MESH":
                evaluated = obj.evaluated_get(depsgraph)
                self.trees.append((obj.name, BVHTree.FromObject(evaluated, depsgraph),
                                   obj.matrix_world.inverted_safe()))

    def contact(self, world_point):
        """Name of the mesh containing `world_point` (ray parity), else None."""
        for name, tree, inverse in self.trees:
            if _inside(tree, inverse @ Vector(world_point)):
                return name
        return None


def _inside(tree, point):
    hits, origin = 0, point.copy()
    for _ in range(64):
        location, _normal, _index, _distance = tree.ray_cast(origin, _RAY)
        if location is None:
            break
        hits += 1
        origin = location + _RAY * 1e-5
    return hits % 2 == 1


def rumble(duration_s=RUMBLE_S):
    """Pulse the WiiMote of the running capture session; True when a controller rumbled."""
    from .. import capture

    session = capture.active_session()
    for source in getattr(session, "sources", ()) or ():
        pulse = getattr(source, "pulse", None)
        if pulse is not None:
            pulse(duration_s)
            return True
    return False


def tilt_rates(accel_g):
    """(right, up) rates in m/s of one accelerometer reading (ax, ay, az) in g, or None.

    The controller's axes (devices/wiimote.py): +X towards its left side with the buttons
    up, +Y towards the IR camera, +Z out of the button face; at rest, level and buttons up,
    it reads (0, 0, 1). Roll = asin(ax / |a|) (right side down: positive), pitch =
    asin(ay / |a|) (IR end up: positive). Each moves the target at TILT_SPEED_M_S times
    (|angle| - TILT_DEAD_ZONE_DEG) / (TILT_FULL_DEG - TILT_DEAD_ZONE_DEG), clipped to [0, 1],
    with the angle's sign; zero inside the dead zone. None for a reading that is not finite
    or not about 1 g (shaken: not a tilt).
    """
    try:
        ax, ay, az = (float(v) for v in accel_g)
    except (TypeError, ValueError):
        return None
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    if not (math.isfinite(norm) and _TILT_G_RANGE[0] <= norm <= _TILT_G_RANGE[1]):
        return None

    def rate(component):
        angle = math.degrees(math.asin(max(-1.0, min(1.0, component / norm))))
        share = (abs(angle) - TILT_DEAD_ZONE_DEG) / (TILT_FULL_DEG - TILT_DEAD_ZONE_DEG)
        return math.copysign(TILT_SPEED_M_S * min(max(share, 0.0), 1.0), angle)

    return rate(ax), rate(ay)


class TiltFeed:
    """The WiiMote accelerometer samples of the running capture session, as target motion.

    `attach(session)` adds a sink to the session's sources that keeps the ACCEL samples of
    its WiiMotes (by their source type, `commands.controller_kind`) while steering is on;
    `take_displacement()` (main thread) integrates what came in since the last call into a
    (right, up) distance in metres: each sample's rates over the time since the previous
    sample (at most TILT_MAX_GAP_S). Stale, untracked and implausible samples move nothing.
    """

    def __init__(self):
        self.enabled = False
        self._lock = threading.Lock()
        self._pending = []
        self._last_t_ns = None
        self._session = None
        # One bound method, kept: sources remove a sink by identity, and every attribute
        # access would make a new one.
        self.sink = self._keep

    def toggle(self, session):
        """Steering on (listening to `session`'s sources) or off; False without a session."""
        if self.enabled:
            self.detach()
            return True
        if session is None:
            return False
        self.attach(session)
        return True

    def attach(self, session):
        self.detach()
        self._session = session
        self._last_t_ns = None
        self.enabled = True
        for source in session.sources:
            source.add_sink(self.sink)

    def detach(self):
        if self._session is not None:
            for source in self._session.sources:
                source.remove_sink(self.sink)
        self._session = None
        self.enabled = False
        with self._lock:
            self._pending = []

    def _keep(self, sample):
        # In the source's reader thread: keep the sample, nothing else.
        if sample.kind is Kind.ACCEL and self._session is not None and commands.controller_kind(
                self._session.source_types.get(sample.source)) == commands.WIIMOTE:
            with self._lock:
                self._pending.append(sample)
                if len(self._pending) > _TILT_PENDING_MAX:  # nobody applying them (no ticks): keep the newest
                    del self._pending[:-_TILT_PENDING_MAX]

    def take_displacement(self):
        """(right, up) metres the samples since the last call move the target."""
        with self._lock:
            samples, self._pending = self._pending, []
        right = up = 0.0
        for sample in sorted(samples, key=lambda s: s.t_host_ns):
            previous, self._last_t_ns = self._last_t_ns, sample.t_host_ns
            if previous is None or sample.flags & (FLAG_STALE | FLAG_UNTRACKED):
                continue
            rates = tilt_rates(sample.data)
            if rates is None:
                continue
            dt = min(max(sample.t_host_ns - previous, 0) * 1e-9, TILT_MAX_GAP_S)
            right += rates[0] * dt
            up += rates[1] * dt
        return right, up


class FollowSession:
    """One cluster following one target Empty (see the module docstring)."""

    def __init__(self, context, spec, target, mode="PARAM", environment=None, warm_start=None):
        self.spec = spec
        self.target_name = target.name
        self.mode = mode
        self.setup = training_setup(spec, target)
        self.result = warm_start
        self.motion = None
        self.matrix = None
        self.solves = 0
        self.contact = None
        self.rumbles = 0
        self.last_solve_ms = 0.0
        self._loop_t0 = time.perf_counter()
        self.tilt = TiltFeed()
        self.probe = EnvironmentProbe(environment, context.evaluated_depsgraph_get()) if environment else None
        anim_data = spec.armature.animation_data
        self.stashed_action = anim_data.action if anim_data is not None else None
        self.stashed_slot = anim_data.action_slot if anim_data is not None else None
        if self.stashed_action is not None:
            anim_data.action = None  # its keys would override the live pose

    @property
    def target(self):
        return bpy.data.objects.get(self.target_name)

    def update(self, context, now=None):
        """Re-solve if the target moved, pose the armature; True when it re-solved."""
        target = self.target
        if target is None:
            raise RuntimeError(f"the target '{self.target_name}' was deleted")
        right, up = self.tilt.take_displacement()
        if right or up:
            move_target(target, right, up)
            context.view_layer.update()  # the matrix below is the moved one
        matrix = target.matrix_world.copy()
        moved = self.matrix is None or any(
            abs(a - b) > 1e-7 for row_a, row_b in zip(matrix, self.matrix) for a, b in zip(row_a, row_b))
        if moved:
            self.matrix = matrix
            self.result = self.setup.blender.solve(self.setup.target_vector(matrix), warm_start=self.result)
            _last_results[(self.spec.name, self.target_name)] = self.result
            self.solves += 1
            self.last_solve_ms = self.result.time_s * 1000.0
            self._check_contact(matrix.translation)
            if self.mode == "LOOP":
                self.motion = blended_motion(self.setup, self.result, "follow", 1)
            else:
                rotations, root = self.setup.blender.blend_param_pose(self.result)
                self._pose(rotations, root)
        if self.mode == "LOOP" and self.motion is not None:
            now = time.perf_counter() if now is None else now
            row = int((now - self._loop_t0) * self.motion.fps) % self.motion.n_frames
            self._pose(self.motion.rotations[row], self.motion.root_translation[row])
        return moved

    def _pose(self, rotations, root):
        locations = np.zeros((self.setup.skeleton.n_joints, 3))
        locations[0] = root
        self.setup.bridge.write_pose(self.spec.armature, rotations, locations)

    def _check_contact(self, location):
        previous = self.contact
        self.contact = self.probe.contact(location) if self.probe is not None else None
        if self.contact is not None and previous is None and rumble():
            self.rumbles += 1

    def status(self):
        """The status line: target, error, solve time, contact."""
        if self.result is None:
            return f"Following '{self.target_name}'"
        errors = self.setup.world_errors(self.result.errors)
        text = (f"Following '{self.target_name}' with '{self.spec.name}': error {max(errors) * 1000:.2f} mm, "
                f"{self.last_solve_ms:.2f} ms, {self.solves} solves")
        if not self.result.reached:
            text += " (outside the cover)"
        if self.contact is not None:
            text += f"  |  TARGET INSIDE '{self.contact}'"
        return text

    def finish(self, restore=True):
        """Stop listening to the WiiMote's tilt; give the armature its Action back (when `restore`)."""
        self.tilt.detach()
        if restore and self.stashed_action is not None:
            anim_data = self.spec.armature.animation_data_create()
            anim_data.action = self.stashed_action
            if self.stashed_slot is not None:
                anim_data.action_slot = self.stashed_slot


def last_result(cluster_name, target_name):
    """The last solution of `cluster_name` toward `target_name` (a warm start), or None."""
    return _last_results.get((cluster_name, target_name))


class FollowJob(modal_runner.ModalJob):
    """A FollowSession on the modal runner: one update per timer tick until Esc."""

    timer_step_s = 1.0 / 60.0
    redraws_viewport = True
    undo_refused = "Undo is off while following a target: press Esc to stop first"

    def __init__(self, make_session):
        self._make_session = make_session
        self.session = None
        self._messages = []
        self._stop = None
        self._contact_reported = None

    def start(self, context):
        self.session = self._make_session(context)
        _active.append(self.session)

    def step(self, context):
        if self._stop is not None:
            self._end(f"Stopped following ({self._stop}): {self.session.solves} solves")
            return True
        self.session.update(context)
        contact = self.session.contact
        if contact != self._contact_reported:
            if contact is not None:
                self._messages.append(("WARNING", f"The target is inside '{contact}'"))
            self._contact_reported = contact
        return False

    def request_stop(self, reason):
        self._stop = reason

    def abort(self, reason):
        if self.session is not None:
            self._end(f"Follow ended ({reason})")

    def _end(self, text):
        self.session.finish(restore=True)
        if self.session in _active:
            _active.remove(self.session)
        self._messages.append(("INFO", text))

    def pop_messages(self):
        out, self._messages = self._messages, []
        return out

    @property
    def header_text(self):
        return self.session.status() if self.session is not None else None

    @property
    def redraw_serial(self):
        return self.session.solves if self.session is not None else None


# -- WiiMote commands: the D-pad moves the followed target ---------------------------------

_depth_mode = [False]


def view_axes():
    """(right, up, forward) of the first 3D viewport's view (world axes without one)."""
    screen = getattr(bpy.context, "screen", None)
    for area in screen.areas if screen else ():
        if area.type == "VIEW_3D":
            rotation = area.spaces.active.region_3d.view_rotation
            return rotation @ Vector((1, 0, 0)), rotation @ Vector((0, 1, 0)), rotation @ Vector((0, 0, -1))
    return Vector((1, 0, 0)), Vector((0, 0, 1)), Vector((0, 1, 0))


def move_target(target, right, up):
    """Move `target` `right` metres along the view's right and `up` along its up (along its
    forward while the D-pad's up/down is on depth)."""
    axis_right, axis_up, forward = view_axes()
    target.location += axis_right * right + (forward if _depth_mode[0] else axis_up) * up


_NUDGES = {"left": (-1.0, 0.0), "right": (1.0, 0.0), "up": (0.0, 1.0), "down": (0.0, -1.0)}


def _nudge(direction):
    def run(_press):
        if not _active:
            return False
        target = _active[-1].target
        if target is None:
            return False
        right, up = _NUDGES[direction]
        move_target(target, right * NUDGE_M, up * NUDGE_M)
        return True
    return run


def _toggle_tilt(_press):
    """Tilt steering of the followed target on/off (needs a running capture session to turn on)."""
    if not _active:
        return False
    from .. import capture

    return _active[-1].tilt.toggle(capture.active_session())


def _toggle_depth(_press):
    if not _active:
        return False
    _depth_mode[0] = not _depth_mode[0]
    return True


#: (command name, button, run, description): bound while the extension is enabled
TARGET_COMMANDS = tuple(
    (f"target_{d}", d, _nudge(d), f"Move the followed target {d} in the view plane") for d in
    ("left", "right", "up", "down")) + (
    ("target_depth_toggle", "one", _toggle_depth, "Switch the D-pad's up/down between height and depth"),
    ("target_tilt_toggle", "plus", _toggle_tilt, "Steer the followed target by tilting the WiiMote (on/off)"),)


@bpy.app.handlers.persistent
def _forget_results(*_args):
    """Another file: its clusters and targets are not the ones solved before."""
    _last_results.clear()


def register():
    for name, button, run, description in TARGET_COMMANDS:
        commands.add_command(name, run, description)
        commands.bind(commands.WIIMOTE, button, name)
    bpy.app.handlers.load_post.append(_forget_results)


def unregister():
    if _forget_results in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_forget_results)
    for name, _button, _run, _description in TARGET_COMMANDS:
        commands.remove_command(name)
    for session in _active:
        session.tilt.detach()  # no sink of this module may stay on a running session's sources
    _active.clear()
    _last_results.clear()
