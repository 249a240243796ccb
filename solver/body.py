"""The body-part vocabulary: the one definition of sides, fingers, bone-map roles, tracked
parts, vest parts and glove channels that the solver, the rig profiles and the capture core
all speak.

Pure data, no imports. `demoblend_addon/devices/` keeps its own copy of the finger names
(`devices/glove.py`) because the device layer imports nothing outside its package; a test
(`tests/solver/test_mapping.py`) holds the two equal.

Words used the same way everywhere:

- a *side* is ``'L'`` or ``'R'``, the suffix of a sided role or part (``hand.L``);
- a *role* is what a bone plays in DemoBlend's bone map (DESIGN.md §4): `CENTRE_ROLES`,
  the sided `ARM_ROLES`, the optional sided `LEG_ROLES`, the sided finger roles ``{finger}_{phalanx:02d}.{side}``;
  ``spine`` is the one role holding an ordered list of bones (`CHAIN_ROLES`);
- a *part* is what a device measures: a tracked part carries a tracker (`TRACKED_PARTS`),
  a vest part an IMU (`VEST_PARTS`). A part name is also the role of the bone it drives,
  except ``spine``, whose tracker or sensor drives the root;
- a *glove channel* is the channel name a data glove's curls arrive on, per side;
- a *suit* is what the performer wears (`SUITS`: the trackers or the IMU vest), which
  picks the mapper. The word "kind" is kept for the device layer's sample `Kind`.
"""

SIDES = ("L", "R")
FINGERS = ("thumb", "index", "middle", "ring", "pinky")
PHALANGES = (1, 2, 3)

# -- bone-map roles (DESIGN.md §4) -----------------------------------------------------------
CENTRE_ROLES = ("root", "spine", "neck", "head")
# The three bones the arm IK solves (and the vest drives), shoulder to wrist.
ARM_CHAIN = ("upper_arm", "forearm", "hand")
ARM_ROLES = ("clavicle",) + ARM_CHAIN
BODY_ROLES = CENTRE_ROLES + tuple(f"{role}.{side}" for side in SIDES for role in ARM_ROLES)
# The legs, hip to ankle: optional (an upper-body rig has none); with them the tracker
# mapper keeps the feet planted while the root moves (`legs`). Bones below the foot (toes)
# keep their rest pose, so they need no role.
LEG_CHAIN = ("thigh", "shin", "foot")
LEG_ROLES = tuple(f"{role}.{side}" for side in SIDES for role in LEG_CHAIN)
FINGER_ROLES = tuple(f"{finger}_{k:02d}.{side}" for side in SIDES for finger in FINGERS for k in PHALANGES)
# Every role, in the order of the sample rig's bone map (`demoblend_addon.humanoid.BONE_MAP`)
# and of the panel.
ROLES = BODY_ROLES + LEG_ROLES + FINGER_ROLES
# Roles that hold an ordered list of bones instead of one bone.
CHAIN_ROLES = frozenset({"spine"})

# -- device parts ------------------------------------------------------------------------------
# The paper's four trackers (§3).
TRACKED_PARTS = ("spine", "head", "hand.L", "hand.R")
# The IMU vest's segments (devices.md §3); spine and head are required, an arm segment
# without a sensor stays at rest.
VEST_PARTS = ("spine", "head", "upper_arm.L", "upper_arm.R", "forearm.L", "forearm.R", "hand.L", "hand.R")
VEST_REQUIRED_PARTS = ("spine", "head")
# side -> the channel a data glove on that hand sends its five curls (thumb..pinky) on.
GLOVE_CHANNELS = {"L": "glove.L", "R": "glove.R"}

# -- suits: what the performer wears, so which mapper drives the rig ---------------------------
# (Stored calibrations name the suit under the key "kind"; the device layer's `Kind` is a
# sample's data kind, POSE, ORIENTATION, ..., another thing.)
TRACKER_SUIT = "trackers"   # the four trackers (+ glove): `mapping.TrackerMapper`
VEST_SUIT = "vest"          # the IMU vest (+ a position tracker, + glove): `vest.VestMapper`
SUITS = (TRACKER_SUIT, VEST_SUIT)
