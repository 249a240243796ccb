"""Is the T-pose a T-pose? Checks of a tracker calibration's pose, as structured results.

Eq. 1 scales every hand about the point midway between the hands at the T-pose, taken to
be the spine at shoulder height. Held with the arms 10 degrees low, that point is 9 cm
too low and every hand target of the take rises by as much; with the hand trackers
swapped the performer faces backwards. Neither shows in the calibration's own numbers, so
`check_tpose` measures the pose against what a T-pose is:

* ``arm.L`` / ``arm.R`` -- each arm horizontal: the hand level with the shoulders. The
  shoulders are not tracked; their height is the head tracker's height times
  `SHOULDER_HEIGHT_RATIO` (a person's shoulder height over eye level, measured on the
  shipped performers to within 1.5 %), and the angle is the hand's drop below it over the
  arm's length (`ARM_SPAN_SHARE` of the span between the hands). Warned beyond
  `ARM_LEVEL_DEG`, refused beyond `ARM_LEVEL_REFUSE_DEG`.
* ``hands_level`` -- one hand higher than the other (a tilted T-pose), beyond `HANDS_LEVEL_DEG`.
* ``head_upright`` -- the head tracker sideways off the line between the hands' midpoint
  and straight up (the head or trunk tilted), beyond `HEAD_UPRIGHT_DEG`.
* ``hands_swapped`` -- the left hand's tracker on the right: the head (glasses, in front
  of the head) is then behind the spine tracker (on the back) as seen from the hands'
  front. Refused.

`check_tpose(tpose, up=(0, 0, 1)) -> [TposeCheck]`, one per check, each with its field,
measured value, limit, unit, `ok`, `severity` ('ok', 'warning', 'error') and a message
("left arm 10° low"); `failed(checks)` keeps the failed ones, `refused(checks)` the errors.
Decide on the fields, never on the message. `straighten_tpose(tpose, checks)` swings an
arm found off level back to level before it is calibrated on (the tracker mapper does,
and says so in the check's message). Pure numpy.
"""

import math
from dataclasses import asdict, dataclass

import numpy as np

from . import quat
from .errors import SolverError

# Shoulder height / head tracker height for a person standing straight: 0.873 and 0.862
# on the two performers the tests use (glasses on the head); 0.865 sits between them.
SHOULDER_HEIGHT_RATIO = 0.865
# One arm (shoulder to wrist) as a share of the span between the wrists in a T-pose.
ARM_SPAN_SHARE = 0.38
ARM_LEVEL_DEG = 5.0
ARM_LEVEL_REFUSE_DEG = 25.0
HANDS_LEVEL_DEG = 5.0
HEAD_UPRIGHT_DEG = 10.0
# The head must be at least this far (m) behind the spine tracker to call the hands swapped.
SWAPPED_MARGIN_M = 0.03

SIDE_WORDS = {"L": "left", "R": "right"}


@dataclass(frozen=True)
class TposeCheck:
    """One check of a T-pose: what was measured against which limit, and what it means."""

    field: str          # 'arm.L', 'arm.R', 'hands_level', 'head_upright', 'hands_swapped'
    measured: float     # in `unit`; for the arms, degrees below horizontal (negative: above)
    limit: float        # |measured| beyond this fails
    unit: str
    ok: bool
    severity: str       # 'ok', 'warning' (calibrated, told) or 'error' (refused)
    message: str

    def to_dict(self):
        return asdict(self)


def failed(checks):
    """The checks that did not pass."""
    return [c for c in checks if not c.ok]


def refused(checks):
    """The checks that refuse the calibration."""
    return [c for c in checks if c.severity == "error"]


def _point(tpose, part):
    try:
        value = tpose[part]
        position = np.asarray(value[0], dtype=float).reshape(-1, 3).mean(axis=0)
    except (KeyError, TypeError, ValueError, IndexError):
        raise SolverError(f"the T-pose has no usable sample for the '{part}' tracker") from None
    if not np.all(np.isfinite(position)):
        raise SolverError(f"the T-pose sample of '{part}' is not finite")
    return position


def check_tpose(tpose, up=(0.0, 0.0, 1.0)):
    """Check a T-pose {part: (position, rotation)} (capture space, the floor through the
    origin; bursts are averaged; positions are the body points, set-up sheet applied)."""
    up = np.asarray(up, dtype=float)
    up = up / np.linalg.norm(up)
    left, right, head, spine = (_point(tpose, p) for p in ("hand.L", "hand.R", "head", "spine"))
    checks = []
    across = left - right
    span = float(np.linalg.norm(across))
    if span < 0.2:
        raise SolverError("the hand trackers are less than 20 cm apart: is the performer standing in a T-pose?")
    arm = ARM_SPAN_SHARE * span
    shoulder_height = SHOULDER_HEIGHT_RATIO * float(head @ up)
    for side, hand in (("L", left), ("R", right)):
        drop = shoulder_height - float(hand @ up)
        angle = math.degrees(math.asin(max(-1.0, min(1.0, drop / arm))))
        ok = abs(angle) <= ARM_LEVEL_DEG
        severity = "ok" if ok else ("error" if abs(angle) > ARM_LEVEL_REFUSE_DEG else "warning")
        word = "low" if angle > 0 else "high"
        message = (f"{SIDE_WORDS[side]} arm level ({abs(angle):.0f}° {word})" if ok else
                   f"{SIDE_WORDS[side]} arm {abs(angle):.0f}° {word}: hold both arms horizontal, "
                   f"hands at shoulder height")
        checks.append(TposeCheck(f"arm.{side}", angle, ARM_LEVEL_DEG, "deg", ok, severity, message))
    tilt = math.degrees(math.asin(max(-1.0, min(1.0, float(across @ up) / span))))
    ok = abs(tilt) <= HANDS_LEVEL_DEG
    higher = "left" if tilt > 0 else "right"
    checks.append(TposeCheck("hands_level", tilt, HANDS_LEVEL_DEG, "deg", ok, "ok" if ok else "warning",
                             "hands level" if ok else f"the {higher} hand is {abs(tilt):.0f}° higher than the other"))
    lateral = across - up * float(across @ up)
    lateral /= max(float(np.linalg.norm(lateral)), 1e-9)
    centre = 0.5 * (left + right)
    above = float((head - centre) @ up)
    sideways = float((head - centre) @ lateral)
    lean = math.degrees(math.atan2(sideways, max(above, 1e-9)))
    ok = abs(lean) <= HEAD_UPRIGHT_DEG
    toward = "left" if lean > 0 else "right"
    checks.append(TposeCheck("head_upright", lean, HEAD_UPRIGHT_DEG, "deg", ok, "ok" if ok else "warning",
                             "head upright" if ok else f"head tilted {abs(lean):.0f}° to the {toward}: stand straight"))
    # the front the hands imply: (left - right) x up
    front = np.cross(lateral, up)
    ahead = float((head - spine) @ front)
    ok = ahead > -SWAPPED_MARGIN_M
    checks.append(TposeCheck("hands_swapped", ahead, SWAPPED_MARGIN_M, "m", ok, "ok" if ok else "error",
                             "hand trackers on their sides" if ok else
                             "the hand trackers look swapped (left on the right hand): the head is "
                             f"{-ahead * 100:.0f} cm behind the spine tracker as the hands face"))
    return checks


def straighten_tpose(tpose, checks, up=(0.0, 0.0, 1.0), points=None):
    """The T-pose with each arm that `checks` found off level (a 'warning' of ``arm.L`` /
    ``arm.R``) swung back to level: the hand's sample (position and rotation) turned about
    the estimated shoulder, by the measured angle, about the body's front. Returns
    (tpose, {side: degrees turned}); the other parts and the arms found level are as given.
    `points`: the body points the checks measured (the trackers with the set-up sheet
    applied), where the shoulder is estimated from; default `tpose` itself.

    The shoulder is where the checks put it: at `SHOULDER_HEIGHT_RATIO` of the head
    tracker's height, `ARM_SPAN_SHARE` of the span in from the hand along the hands' line.
    A T-pose held 10 degrees low then calibrates about as one held level, instead of
    every hand target of the take riding ~9 cm high.
    """
    up = np.asarray(up, dtype=float)
    up = up / np.linalg.norm(up)
    by_field = {c.field: c for c in checks}
    points = tpose if points is None else points
    left, right = _point(points, "hand.L"), _point(points, "hand.R")
    across = left - right
    lateral = across - up * float(across @ up)
    lateral /= max(float(np.linalg.norm(lateral)), 1e-9)
    front = np.cross(lateral, up)
    span = float(np.linalg.norm(across))
    shoulder_height = SHOULDER_HEIGHT_RATIO * float(_point(points, "head") @ up)
    out, turned = dict(tpose), {}
    for side, hand, outward in (("L", left, lateral), ("R", right, -lateral)):
        check = by_field.get(f"arm.{side}")
        if check is None or check.ok or check.severity != "warning":
            continue
        angle = math.radians(check.measured)
        level = hand - up * float(hand @ up)
        shoulder = level - outward * (ARM_SPAN_SHARE * span * math.cos(angle)) + up * shoulder_height
        # a positive angle is an arm low: lift it, turning outward -> up about outward x up
        swing = quat.from_axis_angle(np.cross(outward, up), angle)
        position, rotation = tpose[f"hand.{side}"]
        position = np.asarray(position, dtype=float)
        rotation = np.asarray(rotation, dtype=float)
        out[f"hand.{side}"] = (shoulder + quat.rotate(swing, position - shoulder), quat.multiply(swing, rotation))
        turned[side] = check.measured
    return out, turned
