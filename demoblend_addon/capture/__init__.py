"""Live capture: device sources -> mapping -> the pose on the armature, and takes recorded.

The rooms, each with one job:

| module | what |
|---|---|
| `session` | `LiveSession` (sources -> mapping -> pose, recording, calibration requests) and its frozen `SessionConfig` |
| `take_recording`, `gloves` | the session's halves that write a take's Action and calibrate a data glove |
| `setup` | the scene's capture settings -> a `SessionConfig` and the device sources |
| `offline` | take files headless: calibrate from a take's T-pose, `run_take` |
| `jobs` | the stream and the calibration countdown as `modal_runner` jobs |
| `calibration_store` | the one save / load of a calibration: the Armature and the performer file |
| `registry` | the running session, the app handlers that stop it, the recorded-take count |
| `common` | `CaptureError`, user folders, loading a take file, the rig's bone map and `Mapping` |

The names below are the package's face for operators, panels and scripts.
"""

from ..mapping_adapter import Mapping  # noqa: F401
from ..rig import RigBridge  # noqa: F401
from .calibration_store import (  # noqa: F401
    glove_summary, load_calibration, read_performer_file, save_calibration, store_glove_calibration,
    stored_glove_calibration, write_performer_file,
)
from .common import (  # noqa: F401
    CaptureError, armature_bone_map, load_take, mapping_for, mapping_for_take, take_kind, take_setup,
    user_directory,
)
from .gloves import GLOVE_CAPTURE_READINGS  # noqa: F401
from .jobs import CountdownJob, StreamJob  # noqa: F401
from .offline import calibrate_from_take, calibrate_take_file, run_take  # noqa: F401
from .registry import active_session, push_undo_step, recorded_take_count, register, stop_all, unregister  # noqa: F401
from .session import COUNTDOWN_WINDOW, HOME_WINDOW, NOW_WINDOW, LiveSession, SessionConfig  # noqa: F401
from .setup import performer_file_path, session_from_settings  # noqa: F401
