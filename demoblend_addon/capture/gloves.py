"""The data glove's open hand and fist, captured live: the live session's glove half.

`calibrate_glove` captures a data glove's open hand and fist from its newest raw readings;
from then on the glove source sends 0..1 curls, and the calibration is stored with the
T-pose one (on the armature and in the performer file, `calibration_store`). Two kinds of
glove: a glove source of its own (5DT, CSV: its parser keeps the newest raw readings) and a
glove that comes through the IMU vest (MDV1: the vest's parser normalises each glove
channel through `glove_calibrations`; the session keeps its newest raw readings with a
sink of its own on the vest source, as the recorder keeps no raw glove counts).
"""

from __future__ import annotations

from collections import deque

from ..devices.glove import FingerCalibration
from ..devices.sample import FLAG_UNCALIBRATED, Kind
from ..devices.source import SourceState
from ..mapping_adapter import FINGER_CHANNELS
from .calibration_store import store_glove_calibration, stored_gloves_or_empty, update_performer_glove
from .common import CaptureError

#: raw readings one glove capture averages (a quarter second of a 60 Hz glove)
GLOVE_CAPTURE_READINGS = 15
#: the two hand poses a glove calibration captures, and the FingerCalibration method of each
GLOVE_POSES = {"OPEN": ("open hand", "capture_open"), "FIST": ("fist", "capture_fist")}


def _through_vest(source):
    """A source whose parser normalises the gloves that come through it (the MDV1 vest)."""
    return isinstance(getattr(getattr(source, "parser", None), "glove_calibrations", None), dict)


class GloveCalibration:
    """Mixed into `session.LiveSession`: its gloves, calibrated from their raw readings."""


    def glove_inputs(self):
        """[(source, channel)] of the gloves this session can calibrate: the sources that
        normalise their readings through a FingerCalibration and keep the raw ones, and the
        gloves seen coming through a vest whose parser normalises them."""
        out = []
        for source in self.sources:
            parser = getattr(source, "parser", None)
            if isinstance(getattr(parser, "calibration", None), FingerCalibration) and hasattr(parser, "recent_raw"):
                out.append((source, parser.channel))
            elif _through_vest(source):
                out += [(source, channel) for channel in sorted(self._vest_raw_gloves(source))]
        return out

    def apply_glove_calibration(self, gloves):
        """Give each glove its stored open-hand / fist readings ({channel: dict})."""
        for source in self.sources:
            parser = getattr(source, "parser", None)
            if isinstance(getattr(parser, "calibration", None), FingerCalibration) and parser.channel in gloves:
                # one attribute swap: the reader thread normalises with the old or the new map
                parser.calibration = FingerCalibration.from_dict(gloves[parser.channel])
            elif _through_vest(source):
                self._vest_raw_gloves(source)  # start keeping its raw glove readings
                for channel in FINGER_CHANNELS:  # a vest's gloves, whether seen yet or not
                    if channel in gloves:
                        parser.glove_calibrations[channel] = FingerCalibration.from_dict(gloves[channel])

    def _vest_raw_gloves(self, source):
        """{channel: the newest raw readings} of the gloves coming through a vest source, kept
        by a sink of their own (the recorder keeps no raw glove counts)."""
        kept = getattr(self, "_raw_gloves", None)
        if kept is None:
            kept = self._raw_gloves = {}
        if source.name not in kept:
            readings = kept[source.name] = {}

            def keep_raw(sample):  # a reader thread: one deque append per raw glove sample
                if sample.kind is Kind.SCALARS and sample.flags & FLAG_UNCALIBRATED and sample.channel in FINGER_CHANNELS:
                    readings.setdefault(sample.channel, deque(maxlen=GLOVE_CAPTURE_READINGS)).append(
                        tuple(float(v) for v in sample.data))

            source.add_sink(keep_raw)
        return kept[source.name]

    def _glove_capture(self, source, channel):
        """(the glove's calibration to capture into, its newest raw readings)."""
        parser = source.parser
        if not _through_vest(source):
            return parser.calibration, parser.recent_raw(GLOVE_CAPTURE_READINGS)
        calibration = parser.glove_calibrations.get(channel) or FingerCalibration()
        if calibration.complete:
            # the vest sends this glove's curls, not its readings: nothing raw to capture
            raise CaptureError(f"{source.name} ({channel}) is calibrated already and sends curls: clear its "
                               "glove calibration (Calibrate panel) to capture it again")
        return calibration, list(self._vest_raw_gloves(source).get(channel, ()))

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
            calibration, readings = self._glove_capture(source, channel)
            if source.state not in (SourceState.STREAMING, SourceState.STALE) or not readings:
                raise CaptureError(f"{source.name} ({channel}) sends no readings ({source.state.value}): "
                                   "is the glove connected?")
            captures.append((source, channel, calibration, readings))
        gloves = stored_gloves_or_empty(obj)  # a damaged stored one is replaced by this capture
        done = {}
        for source, channel, calibration, readings in captures:  # every glove checked first: all or nothing
            getattr(calibration, method)(readings)
            if _through_vest(source):
                source.parser.glove_calibrations[channel] = calibration  # the vest normalises through it now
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
