"""The data glove's open hand and fist, captured live: the live session's glove half.

`calibrate_glove` captures a data glove's open hand and fist from its newest raw readings;
from then on the glove source sends 0..1 curls, and the calibration is stored with the
T-pose one (on the armature and in the performer file, `calibration_store`).
"""

from __future__ import annotations

from ..devices.glove import FingerCalibration
from ..devices.source import SourceState
from .calibration_store import store_glove_calibration, stored_gloves_or_empty, update_performer_glove
from .common import CaptureError

#: raw readings one glove capture averages (a quarter second of a 60 Hz glove)
GLOVE_CAPTURE_READINGS = 15
#: the two hand poses a glove calibration captures, and the FingerCalibration method of each
GLOVE_POSES = {"OPEN": ("open hand", "capture_open"), "FIST": ("fist", "capture_fist")}


class GloveCalibration:
    """Mixed into `session.LiveSession`: its gloves, calibrated from their raw readings."""


    def glove_inputs(self):
        """[(source, channel)] of the gloves this session can calibrate: the sources that
        normalise their readings through a FingerCalibration and keep the raw ones."""
        out = []
        for source in self.sources:
            parser = getattr(source, "parser", None)
            if isinstance(getattr(parser, "calibration", None), FingerCalibration) and hasattr(parser, "recent_raw"):
                out.append((source, parser.channel))
        return out

    def apply_glove_calibration(self, gloves):
        """Give each glove source its stored open-hand / fist readings ({channel: dict})."""
        for source, channel in self.glove_inputs():
            if channel in gloves:
                # one attribute swap: the reader thread normalises with the old or the new map
                source.parser.calibration = FingerCalibration.from_dict(gloves[channel])

    def calibrate_glove(self, pose):
        """Capture the open hand ('OPEN') or the fist ('FIST') from every glove's newest raw
        readings; store them on the armature and in the performer file. -> {channel: complete}"""
        if pose not in GLOVE_POSES:
            raise CaptureError(f"glove pose must be one of {', '.join(GLOVE_POSES)}, not {pose!r}")
        what, method = GLOVE_POSES[pose]
        inputs = self.glove_inputs()
        if not inputs:
            raise CaptureError("no data glove to calibrate in this stream: enable the 5DT or CSV glove in the "
                               "DemoBlend Devices panel")
        obj = self.object
        if obj is None:
            raise CaptureError(f"armature '{self.object_name}' is gone")
        captures = []
        for source, channel in inputs:
            readings = source.parser.recent_raw(GLOVE_CAPTURE_READINGS)
            if source.state not in (SourceState.STREAMING, SourceState.STALE) or not readings:
                raise CaptureError(f"{source.name} ({channel}) sends no readings ({source.state.value}): "
                                   "is the glove connected?")
            captures.append((source, channel, readings))
        gloves = stored_gloves_or_empty(obj)  # a damaged stored one is replaced by this capture
        done = {}
        for source, channel, readings in captures:  # every glove checked first: all or nothing
            calibration = source.parser.calibration
            getattr(calibration, method)(readings)
            gloves[channel] = calibration.to_dict()
            done[channel] = calibration.complete
        store_glove_calibration(obj, gloves)
        try:
            in_file = update_performer_glove(self.performer_path, gloves)
        except CaptureError as exc:  # the armature has it: the next T-pose calibration rewrites the file
            in_file = False
            self._message("WARNING", f"performer file not updated: {exc}")
        for channel, complete in done.items():
            step = "the fingers follow the glove" if complete else \
                f"now capture the {'fist' if pose == 'OPEN' else 'open hand'}"
            self._message("INFO", f"{channel}: {what} captured; {step}"
                                  + (f" (saved in {self.performer_path})" if in_file else ""))
        return done
