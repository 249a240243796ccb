"""Scene settings -> a frozen session config -> sources: how the Devices panel becomes a session.

`session_from_settings(context, obj)` reads ``Scene.demoblend_capture``: the device sources
it enables (not started, `sources_from_settings`), and a `SessionConfig` (the mapping's
flavour, the stored calibration when it fits, where the raw take and the performer file
go, the options).
"""

from __future__ import annotations

import pathlib
from dataclasses import replace

import bpy

from ..devices.replay import ReplaySource
from ..devices.takefile import TAKE_SUFFIX
from ..mapping_adapter import TRACKERS, VEST
from .calibration_store import has_stored_calibration, stored_gloves_or_empty, stored_or_none
from .common import CaptureError, load_take, take_directory, take_kind, take_setup, timestamp, unique_path, \
    user_directory
from .offline import normalise_take_gloves
from .session import LiveSession, SessionConfig


def _parse_name_map(text, key_type=str):
    """"a=b, c=d" -> {a: b, c: d} (an empty text: None, the source's default)."""
    out = {}
    for item in (text or "").replace(";", ",").split(","):
        item = item.strip()
        if not item:
            continue
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise CaptureError(f"mapping entry {item!r} must read name=body_part")
        try:
            out[key_type(key.strip())] = value.strip()
        except ValueError:
            raise CaptureError(f"mapping entry {item!r}: {key.strip()!r} is not a number") from None
    return out or None


def sources_from_settings(settings, gloves=None):
    """Device sources configured in the scene's DemoBlend capture settings (not started).

    gloves: {glove channel: open/fist readings} (the armature's): a replayed take's raw
    glove readings are normalised through them, as `demoblend.stream(take=...)` does."""
    from ..devices import serial_sources, vmc, vrpn, wiimote_source  # device modules load when first streamed

    sources = []
    if settings.use_replay:
        speed = settings.replay_speed if settings.replay_speed > 0 else None
        take = normalise_take_gloves(load_take(bpy.path.abspath(settings.replay_path)), gloves or {})
        sources.append(ReplaySource(take, speed=speed, loop=settings.replay_loop))
    if settings.use_vmc:
        sources.append(vmc.VMCSource(address=settings.vmc_address or vmc.DEFAULT_ADDRESS, port=settings.vmc_port,
                                     mapping=_parse_name_map(settings.vmc_mapping)))
    if settings.use_vrpn:
        try:
            sources.append(vrpn.VRPNSource(settings.vrpn_device, sensor_map=_parse_name_map(settings.vrpn_sensor_map, int)))
        except ValueError as exc:
            raise CaptureError(str(exc)) from None
    if settings.use_vest:
        sources.append(serial_sources.VestSource(port=settings.vest_port))
    if settings.use_glove:
        if settings.glove_protocol == "5DT":
            sources.append(serial_sources.FiveDtGloveSource(port=settings.glove_port, hand=settings.glove_hand))
        else:
            sources.append(serial_sources.CsvGloveSource(port=settings.glove_port,
                                                         channel=f"glove.{settings.glove_hand}"))
    if settings.use_imu:
        sources.append(serial_sources.Bno08xRvcSource(port=settings.imu_port, channel=settings.imu_channel))
    if settings.use_wiimote:
        sources.append(wiimote_source.WiiMoteSource())
    if not sources:
        raise CaptureError("no device source is enabled: turn one on in the DemoBlend Devices panel")
    return sources


def session_config(settings, obj, sources):
    """The `SessionConfig` of a session on `obj` with `sources`, from the scene's settings."""
    live = [s for s in sources if not isinstance(s, ReplaySource)]
    kind = VEST if settings.use_vest else TRACKERS
    raw = None
    if live and settings.save_raw_takes:
        raw = unique_path(take_directory(settings), f"session-{timestamp()}", TAKE_SUFFIX)
    types = {}
    take_file = None
    offsets = None
    position_part = settings.vest_position_part if settings.vest_position_part != "NONE" else None
    for source in sources:
        if isinstance(source, ReplaySource):
            take_types, offsets = take_setup(source.take)
            types.update(take_types)
            take_file = source.take.path
            if kind == TRACKERS:
                kind, take_position = take_kind(source.take)
                position_part = position_part or take_position
    return SessionConfig(
        kind=kind, calibration=stored_or_none(obj, kind), raw_take_path=raw,
        take_prefix=settings.take_prefix or "Take", hide_meshes=settings.hide_deforming_meshes,
        performer=settings.performer, performer_path=performer_file_path(settings), source_types=types,
        take_file=take_file if not live else None, position_part=position_part, tracker_point_offsets=offsets,
        untracked_arms=settings.vest_untracked_arms)


def session_from_settings(context, obj, **changes):
    """A LiveSession for the scene's configured devices on `obj` (not started); `changes`
    replace fields of its config (`push_undo=False` for a script)."""
    settings = context.scene.demoblend_capture
    sources = sources_from_settings(settings, stored_gloves_or_empty(obj))
    config = replace(session_config(settings, obj, sources), **changes)
    session = LiveSession(obj, sources, config)
    if config.calibration is None and has_stored_calibration(obj):
        session.report("WARNING", f"the calibration stored on '{obj.name}' does not fit this {config.kind} "
                                  "stream: stand in a T-pose and calibrate")
    return session


def performer_file_path(settings):
    """The performer file calibrations are saved in, or None when the scene keeps none."""
    if not settings.save_performer_file:
        return None
    name = bpy.path.clean_name(settings.performer or "performer")
    folder = bpy.path.abspath(settings.calibration_directory) if settings.calibration_directory else None
    return pathlib.Path(folder or user_directory("performers")) / f"{name}.json"
