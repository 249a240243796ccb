"""A small, exact take for the capture tests: a T-pose, a Home press, then short demonstrations.

Trackers at 120 Hz (spine, head, both hands), a right glove at 60 Hz and a WiiMote (A
starts and stops each demonstration, B at its stroke), written through the device
layer's TakeWriter like a live session would. Pure Python: importable without bpy.
"""

import math

from demoblend_addon.devices.sample import FLAG_UNCALIBRATED, Kind, Sample
from demoblend_addon.devices.takefile import TakeWriter
from demoblend_addon.devices.wiimote import button_bits, samples_for_button_changes

TRACKER_HZ = 120.0
GLOVE_HZ = 60.0
T0_NS = 5_000_000_000
TPOSE_S = 1.5
HOME_S = 0.75
DEMO_S = 1.5
GAP_S = 0.5

SPINE = (0.0, 0.12, 1.02)
HEAD = (0.0, 0.0, 1.72)
HAND_L = (0.82, 0.0, 1.46)
HAND_R = (-0.82, 0.0, 1.46)
REACH_R = (-0.32, -0.42, 1.18)


def _lerp(a, b, u):
    return tuple(x + (y - x) * u for x, y in zip(a, b))


def demonstrations(n):
    """[(start s, stroke s, end s)] of n demonstrations after the T-pose."""
    out = []
    t = TPOSE_S
    for _ in range(n):
        out.append((t, t + 0.55 * DEMO_S, t + DEMO_S))
        t += DEMO_S + GAP_S
    return out


def hand_r_at(t, demos):
    for start, stroke, end in demos:
        if start <= t <= end:
            u = math.sin(math.pi * (t - start) / (end - start))
            return _lerp(HAND_R, REACH_R, u)
    return HAND_R


def samples(n_demos=2, tracker_source="trackers", glove=True, wiimote=True, glove_raw_scale=None):
    """The take's samples and its demonstrations; with `glove_raw_scale`, the glove sends raw
    readings (curl x scale, flagged uncalibrated) as a glove not calibrated yet does."""
    demos = demonstrations(n_demos)
    duration = demos[-1][2] + GAP_S
    out = []
    n = int(duration * TRACKER_HZ)
    for k in range(n):
        t = k / TRACKER_HZ
        t_ns = T0_NS + int(round(t * 1e9))
        sway = 0.01 * math.sin(2 * math.pi * 0.5 * t)
        parts = {
            "spine": (SPINE[0] + sway, SPINE[1], SPINE[2]),
            "head": (HEAD[0] + sway, HEAD[1], HEAD[2]),
            "hand.L": HAND_L,
            "hand.R": hand_r_at(t, demos),
        }
        for part, p in parts.items():
            out.append(Sample(tracker_source, part, t_ns, None, k, Kind.POSE, tuple(p) + (1.0, 0.0, 0.0, 0.0)))
    if glove:
        for k in range(int(duration * GLOVE_HZ)):
            t = k / GLOVE_HZ
            curl = 0.5 + 0.4 * math.sin(2 * math.pi * 0.3 * t)
            if glove_raw_scale is None:
                data, flags = (curl,) * 5, 0
            else:
                data, flags = (curl * glove_raw_scale,) * 5, FLAG_UNCALIBRATED
            out.append(Sample("glove", "glove.R", T0_NS + int(round(t * 1e9)), None, k, Kind.SCALARS, data, flags))
    if wiimote:
        states = [(T0_NS + int(HOME_S * 1e9), button_bits("home")), (T0_NS + int((HOME_S + 0.1) * 1e9), 0)]
        for start, stroke, end in demos:
            for t, bits in ((start, "a"), (stroke, "b"), (end, "a")):
                t_ns = T0_NS + int(round(t * 1e9))
                states += [(t_ns, button_bits(bits)), (t_ns + 50_000_000, 0)]
        out += samples_for_button_changes("wiimote", states)
    out.sort(key=lambda s: s.t_host_ns)
    return out, demos


SOURCES = [
    {"name": "trackers", "type": "vrpn", "settings": {}},
    {"name": "glove", "type": "serial.5dt", "settings": {}},
    {"name": "wiimote", "type": "hid.wiimote", "settings": {}},
]


def write(path, n_demos=2, **options):
    """Write the take to `path`; returns the demonstrations [(start, stroke, end)] in seconds."""
    data, demos = samples(n_demos, **options)
    with TakeWriter(path, SOURCES, metadata={"performer": "synthetic test performer"}, fsync=False) as writer:
        writer.extend(data)
    return demos
