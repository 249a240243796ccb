"""The one calibration store: the Armature's copy and the performer file, saved and loaded once.

A T-pose calibration is kept in two places: on the Armature (``Armature.demoblend_calibration``,
so a reloaded .blend streams and re-solves takes at once) and, when the scene asks for it,
in a performer file (JSON: the calibration, the raw T-pose it was measured from and the
gloves' open-hand / fist readings, so the same performer can be loaded onto another rig).
`save_calibration()` writes both, `load_calibration()` reads a performer file onto an
armature; every calibration read back (from the Armature or a file) goes through the one
validation `_parse_calibration()`, and whether it fits the rig is checked on the bone map
(`mapping_adapter.calibration_mismatch`), without building a mapper.
The Actions' metadata carry the same JSON (`calibration_json`).

Nothing read back is trusted: a performer file is opened only when it is a regular file
(a FIFO, a device or a directory is refused at once, saying which) and read up to
`MAX_PERFORMER_FILE_BYTES`; every field of it, and of a calibration however it was made
(a file, the Armature, a T-pose measured live or from a take: `measure_calibration`), is
checked for its type and range by one schema (`check_calibration_fields`) -- a
non-finite or absurd scale factor, offset, height or translation is refused with the
file and the field named, before anything on the armature changes.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import os
import pathlib

import numpy as np

from ...solver.errors import SolverError
from ..devices.checks import MAX_ABS_POSITION_M, MAX_ABS_SCALAR
from ..devices.take_reader import not_regular as not_a_regular_file
from ..mapping_adapter import TRACKERS, VEST, calibration_from_dict, calibration_kind, calibration_mismatch
from . import registry
from .common import CaptureError, armature_bone_map, mapping_for, utc_now

log = logging.getLogger(__package__)

#: performer calibration files
PERFORMER_FORMAT = "demoblend-performer"
PERFORMER_VERSION = 1
#: a performer file is a few kilobytes: a larger one is refused before it is parsed
MAX_PERFORMER_FILE_BYTES = 4 * 1024 * 1024

# The ranges a calibration's values must lie in: beyond them a value is damage, a crafted
# file or a T-pose measured from absurd samples, and would carry infinities into the keys.
#: scale factors (rig / performer): a rig in centimetres is 100, a doll 0.01
SCALE_RANGE = (1e-3, 1e3)
#: the performer's shoulder height above the spine tracker's body point (m)
HEIGHT_RANGE = (0.1, 10.0)
#: offsets on the performer's body (tracker -> body point, m)
BODY_OFFSET_MAX_M = 10.0
#: positions, translations and rig offsets (armature units; the devices' bound)
EXTENT_MAX = MAX_ABS_POSITION_M


def calibration_json(calibration):
    """The calibration as the JSON text stored on the Armature and in an Action's metadata."""
    return json.dumps(calibration.to_dict(), sort_keys=True)


def _parse_calibration(kind, data, where):
    """The calibration of flavour `kind` from JSON text or its dict; CaptureError naming `where`."""
    if isinstance(data, str):
        try:
            data = json.loads(data)
        except (ValueError, RecursionError) as exc:
            raise CaptureError(f"the calibration {where} is not valid JSON ({exc}): calibrate again") from None
    check_calibration_fields(kind, data, f"the calibration {where}")
    try:
        return calibration_from_dict(kind, data)
    except (SolverError, TypeError, ValueError) as exc:
        raise CaptureError(f"the calibration {where} is unusable ({exc}): calibrate again") from None


def measure_calibration(mapping, tpose, where):
    """`mapping.calibrate(tpose)`, refused (CaptureError naming the field) when a value of
    it is out of range: a T-pose of absurd samples must not become a calibration."""
    calibration = mapping.calibrate(tpose)
    check_calibration_fields(calibration_kind(calibration), calibration.to_dict(), f"the calibration {where}")
    return calibration


# ---------------------------------------------------------------------------------------
# The schema every calibration and performer file is checked on
# ---------------------------------------------------------------------------------------


def _json_type(value):
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true/false"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "text"
    if isinstance(value, (list, tuple)):
        return "a list"
    return "an object" if isinstance(value, dict) else type(value).__name__


_ABSENT = object()  # "read the value from the object" (None is JSON's null)


class _Fields:
    """Checks the fields of one JSON object, naming `where` and the field in every error."""

    def __init__(self, where, data, prefix=""):
        self.where = where
        self.prefix = prefix
        if not isinstance(data, dict):
            what = f"field '{prefix.rstrip('.')}'" if prefix else "its content"
            raise CaptureError(f"{where}: {what} must be an object, not {_json_type(data)}")
        self.data = data

    def fail(self, name, problem):
        raise CaptureError(f"{self.where}: field '{self.prefix}{name}' {problem}")

    def get(self, name, required):
        """The field's value; `_ABSENT` when an optional field is missing (null is a value)."""
        if name not in self.data:
            if required:
                self.fail(name, "is missing")
            return _ABSENT
        return self.data[name]

    def number(self, name, low, high, required=True, value=_ABSENT, integer=False):
        value = self.get(name, required) if value is _ABSENT else value
        if value is _ABSENT:
            return
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (integer and not isinstance(value, int)):
            self.fail(name, f"must be {'a whole number' if integer else 'a number'}, not {_json_type(value)}")
        if not math.isfinite(value):
            self.fail(name, f"is not finite ({value})")
        if not low <= value <= high:
            self.fail(name, f"is out of range: {value:g} (allowed {low:g} to {high:g})")

    def vector(self, name, n, limit, required=True, rotation=False, value=_ABSENT, allow_empty=False):
        value = self.get(name, required) if value is _ABSENT else value
        if value is _ABSENT or (allow_empty and isinstance(value, (list, tuple)) and not value):
            return
        if not isinstance(value, (list, tuple)) or len(value) != n:
            self.fail(name, f"must be a list of {n} numbers, not {_json_type(value)}"
                            + (f" of {len(value)}" if isinstance(value, (list, tuple)) else ""))
        for k, c in enumerate(value):
            self.number(f"{name}[{k}]", -limit, limit, value=c)
        if rotation or name == "up":
            norm = math.sqrt(sum(float(c) * float(c) for c in value))
            if not norm > 1e-6:
                self.fail(name, "is a zero vector, not " + ("a rotation" if rotation else "a direction"))

    def text(self, name, required=True, choices=None, nullable=False):
        value = self.get(name, required)
        if value is _ABSENT or (value is None and nullable):
            return
        if not isinstance(value, str):
            self.fail(name, f"must be text, not {_json_type(value)}")
        if choices is not None and value not in choices:
            self.fail(name, f"must be one of {', '.join(map(repr, choices))}, not {value!r}")

    def flag(self, name):
        value = self.get(name, False)
        if value is not _ABSENT and not isinstance(value, bool) and value not in (0, 1):
            self.fail(name, f"must be true or false, not {_json_type(value)}")

    def table(self, name, check, required=True):
        """An object {key: value}; `check(fields, key, value)` checks each entry."""
        value = self.get(name, required)
        if value is _ABSENT:
            return
        entries = _Fields(self.where, value, f"{self.prefix}{name}.")
        for key, entry in value.items():
            check(entries, key, entry)


def _bone_names(fields, key, value):
    if not isinstance(value, str):
        fields.fail(key, f"must be a bone name (text), not {_json_type(value)}")


def check_calibration_fields(kind, data, where, prefix=""):
    """CaptureError naming `where` and the field when a calibration's dict (`to_dict()`, a
    file's or the Armature's JSON) has a field of the wrong type or a value out of range."""
    fields = _Fields(where, data, prefix)
    fields.table("bones", _bone_names)
    fields.number("version", 0, 1e6, required=False, integer=True)
    rotations = lambda f, key, value: f.vector(key, 4, 1e3, rotation=True, value=value)  # noqa: E731
    fields.table("mounting_offsets", rotations)
    if kind == VEST:
        fields.vector("heading", 4, 1e3, rotation=True)
        fields.text("position_part", required=False, nullable=True)
        fields.number("scale", *SCALE_RANGE, required=False)
        for name in ("tracker_reference", "rig_reference", "rig_point_offset"):
            fields.vector(name, 3, EXTENT_MAX, required=False)
        return
    fields.table("scale_factors", lambda f, key, value: f.number(key, *SCALE_RANGE, value=value))
    fields.number("root_scale", *SCALE_RANGE)
    fields.number("performer_shoulder_height", *HEIGHT_RANGE)
    for name in ("alignment_rotation", "rig_root_rotation"):
        fields.vector(name, 4, 1e3, rotation=True)
    for name in ("alignment_translation", "performer_root_point", "rig_root_position", "rig_shoulder_point"):
        fields.vector(name, 3, EXTENT_MAX)
    fields.vector("spine_point_offset", 3, BODY_OFFSET_MAX_M)
    fields.vector("up", 3, 1e3, required=False)
    fields.vector("trunk_axis", 3, 1e3, required=False, allow_empty=True)
    fields.vector("head_shoulder_offset", 3, BODY_OFFSET_MAX_M, required=False, allow_empty=True)
    checks = fields.get("tpose_checks", False)
    if checks is not _ABSENT:
        if not isinstance(checks, list) or len(checks) > 32:
            fields.fail("tpose_checks", f"must be a list of up to 32 checks, not {_json_type(checks)}")
        for k, check in enumerate(checks):
            _tpose_check(_Fields(where, check, f"{prefix}tpose_checks[{k}]."))
    fields.flag("heading_only")
    fields.table("tracker_point_offsets", lambda f, key, value: f.vector(key, 3, BODY_OFFSET_MAX_M, value=value),
                 required=False)
    fields.table("rig_point_offsets", lambda f, key, value: f.vector(key, 3, EXTENT_MAX, value=value),
                 required=False)


def _tpose_check(entry):
    """One stored T-pose check (`solver.tpose_checks.TposeCheck.to_dict()`)."""
    for name in ("field", "unit", "message"):
        entry.text(name)
    entry.text("severity", choices=("ok", "warning", "error"))
    entry.number("measured", -1e6, 1e6)
    entry.number("limit", -1e6, 1e6)
    entry.flag("ok")


def _tpose_entry(fields, part, value):
    entry = _Fields(fields.where, value, f"{fields.prefix}{part}.")
    entry.vector("rotation", 4, 1e3, rotation=True)
    entry.vector("position", 3, EXTENT_MAX, required=False)


def _glove_entry(fields, channel, value):
    entry = _Fields(fields.where, value, f"{fields.prefix}{channel}.")
    for pose in ("open", "fist"):
        readings = entry.get(pose, False)
        if readings is _ABSENT or readings is None or readings == []:  # not captured yet
            continue
        if not isinstance(readings, list) or len(readings) > 64:
            entry.fail(pose, f"must be a list of up to 64 readings, not {_json_type(readings)}")
        for k, reading in enumerate(readings):
            entry.number(f"{pose}[{k}]", -MAX_ABS_SCALAR, MAX_ABS_SCALAR, value=reading)


def check_performer_fields(payload, where):
    """CaptureError naming `where` and the field when a performer file's payload has a
    field of the wrong type (the calibration itself: `check_calibration_fields`)."""
    fields = _Fields(where, payload)
    fields.number("version", 0, 1e6, required=False, integer=True)
    for name in ("performer", "rig", "origin", "created_utc"):
        fields.text(name, required=False, nullable=True)
    fields.text("kind", required=False, choices=(TRACKERS, VEST))
    fields.table("tpose", _tpose_entry, required=False)
    fields.table("glove", _glove_entry, required=False)
    if "metadata" in payload:
        _Fields(where, payload["metadata"], "metadata.")
    if "calibration" in payload:
        check_calibration_fields(VEST if payload.get("kind") == VEST else TRACKERS, payload["calibration"], where,
                                 "calibration.")


# ---------------------------------------------------------------------------------------
# Saving: the Armature and the performer file
# ---------------------------------------------------------------------------------------


def save_calibration(obj, calibration, tpose, *, origin, performer="", performer_path=None):
    """Keep a new calibration: in the performer file (when `performer_path`) and on `obj`.

    tpose: {part: (position, rotation)} it was measured from (saved for re-measuring on
    another rig). obj may be None (the armature went away): the file is still written.
    Returns the performer file's path ('' when none).
    """
    path = ""
    if performer_path is not None:
        path = str(write_performer_file(performer_path, calibration, tpose, performer=performer,
                                        rig=obj.name if obj is not None else "", origin=origin,
                                        glove=stored_gloves_or_empty(obj)))
    if obj is not None:
        _store_on_armature(obj, calibration, origin=origin, performer=performer, filepath=path, tpose=tpose)
    return path


def _store_on_armature(obj, calibration, *, origin, performer, filepath, tpose):
    store = obj.data.demoblend_calibration
    store.data = calibration_json(calibration)
    store.kind = "VEST" if calibration_kind(calibration) == VEST else "TRACKERS"
    store.origin = origin
    store.performer = performer
    store.filepath = filepath
    store.created = utc_now()
    store.tpose = json.dumps(_tpose_json(tpose)) if tpose else ""


def write_performer_file(path, calibration, tpose, *, performer="", rig="", origin="", glove=None):
    """A performer calibration file: the calibration, the raw T-pose it came from and the
    gloves' open-hand / fist readings (JSON), written atomically.

    The raw T-pose lets the same performer be calibrated onto another rig later.
    """
    payload = {
        "format": PERFORMER_FORMAT, "version": PERFORMER_VERSION, "created_utc": utc_now(),
        "performer": performer, "rig": rig, "origin": origin, "kind": calibration_kind(calibration),
        "calibration": calibration.to_dict(), "tpose": _tpose_json(tpose or {}), "glove": dict(glove or {}),
    }
    return _write_json_atomically(path, payload)


def _write_json_atomically(path, payload):
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(payload, indent=1, sort_keys=True), encoding="utf-8")
    os.replace(tmp, path)  # never a half-written calibration
    return path


def _tpose_json(tpose):
    out = {}
    for part, value in tpose.items():
        if isinstance(value, tuple) and len(value) == 2:
            out[part] = {"position": [float(c) for c in np.ravel(value[0])],
                         "rotation": [float(c) for c in np.ravel(value[1])]}
        else:
            out[part] = {"rotation": [float(c) for c in np.ravel(value)]}
    return out


def _tpose_from_json(data):
    """{part: (position, rotation)} of a T-pose checked by `check_performer_fields`."""
    out = {}
    for part, value in (data or {}).items():
        rotation = np.asarray(value["rotation"], dtype=float)
        position = np.asarray(value.get("position", (0.0, 0.0, 0.0)), dtype=float)
        out[part] = (position, rotation)
    return out


# ---------------------------------------------------------------------------------------
# Reading back
# ---------------------------------------------------------------------------------------


def has_stored_calibration(obj):
    return bool(obj.data.demoblend_calibration.data)


def stored_calibration(obj, kind):
    """The armature's stored calibration of flavour `kind` that fits this rig; CaptureError
    saying why there is none (none stored, another flavour, damaged, made for other bones)."""
    store = obj.data.demoblend_calibration
    if not store.data or (VEST if store.kind == "VEST" else TRACKERS) != kind:
        raise CaptureError(f"'{obj.name}' has no stored {kind} calibration for this rig: calibrate first")
    calibration = _parse_calibration(kind, store.data, f"stored on '{obj.name}'")
    mismatch = calibration_mismatch(calibration, armature_bone_map(obj))
    if mismatch:
        raise CaptureError(f"the calibration stored on '{obj.name}' does not fit: {mismatch}")
    return calibration


def stored_or_none(obj, kind):
    """The armature's stored calibration when it is of flavour `kind` and fits this rig, else None."""
    try:
        return stored_calibration(obj, kind)
    except CaptureError as exc:
        if obj.data.demoblend_calibration.data:
            log.warning("%s", exc)
        return None


def read_performer_file(path):
    """The payload of a performer file (a dict), checked for its format, version and the
    type of every field; CaptureError naming the file (and the field) otherwise."""
    path = os.fspath(path)
    text = _read_small_text(path)
    try:
        payload = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise CaptureError(f"calibration file {path} is not valid JSON: {exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != PERFORMER_FORMAT:
        raise CaptureError(f"{path} is not a DemoBlend performer calibration file")
    check_performer_fields(payload, f"calibration file {path}")
    if payload.get("version", 0) > PERFORMER_VERSION:
        raise CaptureError(f"{path} is calibration file version {payload['version']}; update DemoBlend")
    return payload


def _read_small_text(path):
    """The text of a regular file of at most MAX_PERFORMER_FILE_BYTES. A FIFO, a device or
    a directory is refused before it is read (a FIFO would block the open: it is opened
    non-blocking and checked again on the descriptor, so no race lets one through)."""
    try:
        what = not_a_regular_file(os.stat(path).st_mode)
    except FileNotFoundError:
        raise CaptureError(f"calibration file {path} does not exist") from None
    except OSError as exc:
        raise CaptureError(f"cannot read calibration file {path}: {exc.strerror or exc}") from None
    if what:
        raise CaptureError(f"{path} is {what}, not a calibration file")
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
        with os.fdopen(fd, "rb") as f:
            what = not_a_regular_file(os.fstat(f.fileno()).st_mode)
            if what:
                raise CaptureError(f"{path} is {what}, not a calibration file")
            data = f.read(MAX_PERFORMER_FILE_BYTES + 1)
    except OSError as exc:
        raise CaptureError(f"cannot read calibration file {path}: {exc.strerror or exc}") from None
    if len(data) > MAX_PERFORMER_FILE_BYTES:
        raise CaptureError(f"calibration file {path} is larger than {MAX_PERFORMER_FILE_BYTES // (1024 * 1024)} MiB: "
                           "not a performer file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise CaptureError(f"calibration file {path} is not UTF-8 text (byte {exc.start})") from None


def load_calibration(obj, path):
    """Put a performer file's calibration (and its gloves') on `obj`; returns how, in words.

    A calibration made for other bones is re-measured for this rig from the file's raw
    T-pose. A stream running on `obj` maps with it from its next tick.
    """
    path = os.fspath(path)
    payload = read_performer_file(path)
    kind = VEST if payload.get("kind") == VEST else TRACKERS
    name = os.path.basename(path)
    tpose = _tpose_from_json(payload.get("tpose"))
    calibration = _parse_calibration(kind, payload.get("calibration"), f"in {name}")
    mismatch = calibration_mismatch(calibration, armature_bone_map(obj))
    how = "as saved"
    if mismatch:
        if not tpose:
            raise CaptureError(f"{name} was made for another rig ({mismatch}) and holds no T-pose "
                               "to re-measure it from")
        # measured on this rig's bones
        calibration = measure_calibration(mapping_for(obj, kind), tpose, f"re-measured from the T-pose in {name}")
        how = "re-measured for this rig from the performer's T-pose"
    origin = f"{name} ({payload.get('origin') or 'performer file'})"
    _store_on_armature(obj, calibration, origin=origin, performer=payload.get("performer", ""), filepath=path,
                       tpose=tpose or None)
    gloves = payload.get("glove") or {}
    if gloves:
        store_glove_calibration(obj, gloves)
        how += f"; {', '.join(sorted(gloves))} calibrated"
    registry.adopt_calibration(obj, calibration, origin, gloves)
    return how


# ---------------------------------------------------------------------------------------
# The gloves' open hand and fist
# ---------------------------------------------------------------------------------------


def stored_glove_calibration(obj):
    """{glove channel: {'open': [...], 'fist': [...]}} stored on the armature ({} when none)."""
    text = obj.data.demoblend_calibration.glove
    try:
        return _parse_gloves(text)
    except ValueError as exc:
        raise CaptureError(f"the glove calibration stored on '{obj.name}' is not valid JSON ({exc}): "
                           "capture the open hand and the fist again") from None


def _parse_gloves(text):
    if not text:
        return {}
    data = json.loads(text)
    return data if isinstance(data, dict) else {}


def stored_gloves_or_empty(obj):
    """The armature's glove calibration ({} when none or damaged): a damaged one is left out
    (and logged) rather than costing a T-pose calibration or a take being processed."""
    try:
        return stored_glove_calibration(obj) if obj is not None else {}
    except CaptureError as exc:
        log.warning("%s", exc)
        return {}


def glove_summary(obj):
    """((channel, complete), ...) of the gloves calibrated on `obj`, for the Calibrate panel.

    Parsed once per stored text (cached on it): a redraw reads one string, never JSON.
    """
    return _glove_summary(obj.data.demoblend_calibration.glove)


@functools.lru_cache(maxsize=8)
def _glove_summary(text):
    try:
        gloves = _parse_gloves(text)
    except ValueError:
        return ()
    return tuple((channel, bool(v.get("open")) and bool(v.get("fist")))
                 for channel, v in sorted(gloves.items()) if isinstance(v, dict))


def store_glove_calibration(obj, gloves):
    """Save the gloves' open-hand / fist readings on the armature, beside its T-pose calibration."""
    obj.data.demoblend_calibration.glove = json.dumps(gloves, sort_keys=True) if gloves else ""


def update_performer_glove(path, glove):
    """Put the gloves' calibration into an existing performer file; False when there is none
    yet (the next T-pose calibration writes it with the gloves)."""
    if path is None or not os.path.isfile(path):
        return False
    payload = read_performer_file(path)
    payload["glove"] = dict(glove)
    _write_json_atomically(path, payload)
    return True
