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
"""

from __future__ import annotations

import functools
import json
import logging
import os
import pathlib

import numpy as np

from ...solver.errors import SolverError
from ..mapping_adapter import TRACKERS, VEST, calibration_from_dict, calibration_kind, calibration_mismatch
from . import registry
from .common import CaptureError, armature_bone_map, mapping_for, utc_now

log = logging.getLogger(__package__)

#: performer calibration files
PERFORMER_FORMAT = "demoblend-performer"
PERFORMER_VERSION = 1


def calibration_json(calibration):
    """The calibration as the JSON text stored on the Armature and in an Action's metadata."""
    return json.dumps(calibration.to_dict(), sort_keys=True)


def _parse_calibration(kind, data, where):
    """The calibration of flavour `kind` from JSON text or its dict; CaptureError naming `where`."""
    if isinstance(data, str):
        try:
            data = json.loads(data)
        except ValueError as exc:
            raise CaptureError(f"the calibration {where} is not valid JSON ({exc}): calibrate again") from None
    try:
        return calibration_from_dict(kind, data)
    except SolverError as exc:
        raise CaptureError(f"the calibration {where} is unusable ({exc}): calibrate again") from None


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


def stored_or_none(obj, kind):
    """The armature's stored calibration when it is of flavour `kind` and fits this rig, else None."""
    store = obj.data.demoblend_calibration
    if not store.data or (VEST if store.kind == "VEST" else TRACKERS) != kind:
        return None
    try:
        calibration = _parse_calibration(kind, store.data, f"stored on '{obj.name}'")
        bone_map = armature_bone_map(obj)
    except CaptureError as exc:
        log.warning("%s", exc)
        return None
    return None if calibration_mismatch(calibration, bone_map) else calibration


def read_performer_file(path):
    """The payload of a performer file (a dict), checked for its format and version."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise CaptureError(f"calibration file {path} does not exist")
    try:
        with open(path, encoding="utf-8") as f:
            payload = json.load(f)
    except ValueError as exc:
        raise CaptureError(f"calibration file {path} is not valid JSON: {exc}") from None
    except OSError as exc:
        raise CaptureError(f"cannot read calibration file {path}: {exc.strerror or exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != PERFORMER_FORMAT:
        raise CaptureError(f"{path} is not a DemoBlend performer calibration file")
    if int(payload.get("version", 0)) > PERFORMER_VERSION:
        raise CaptureError(f"{path} is calibration file version {payload.get('version')}; update DemoBlend")
    return payload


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
        calibration = mapping_for(obj, kind).calibrate(tpose)  # measured on this rig's bones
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
