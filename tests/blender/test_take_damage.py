"""Damaged take files through the operators: a take cut inside a record (a crash, a power
loss) or with a flipped byte gives back every demonstration that ends before the damage,
and the user is told what was skipped, with the file and the byte offset."""

import os
import pathlib
import struct

import bpy
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "sample_rigs" / "takes"
NS = 1_000_000_000


@pytest.fixture(scope="module")
def pointing(tmp_path_factory):
    """The shipped pointing take (regenerated, byte-identical, if not shipped yet)."""
    path = SHIPPED / "pointing.dbtake"
    if path.exists():
        return path
    from sample_rigs import performer

    out = tmp_path_factory.mktemp("takes")
    performer.write_takes(out)
    return out / "pointing.dbtake"


@pytest.fixture
def m(ext):
    class Modules:
        capture = ext("demoblend_addon.capture")
        takefile = ext("demoblend_addon.devices.takefile")
    return Modules


@pytest.fixture
def rig(sample_rig):
    bpy.context.scene.render.fps = 30
    bpy.context.view_layer.objects.active = sample_rig
    bpy.context.scene.demoblend.armature = sample_rig
    assert bpy.ops.demoblend.bone_map_detect() == {"FINISHED"}
    return sample_rig


def sample_records(data, takefile):
    """(start, end, t_host_ns) of every sample record of an intact take, in file order."""
    out = []
    offset = takefile.PREAMBLE.size
    while offset < len(data):
        tag, length = takefile.RECORD_HEAD.unpack_from(data, offset)
        end = offset + takefile.RECORD_HEAD.size + length + takefile.CRC.size
        if tag == takefile.TAG_SAMPLE:
            t_host_ns = takefile.SAMPLE_HEAD.unpack_from(data, offset + takefile.RECORD_HEAD.size)[4]
            out.append((offset, end, t_host_ns))
        offset = end
    return out


def damage_point(m, path):
    """The take's bytes, its demonstrations, and the sample record halfway between the end
    of the first half of them and the start of the next: where the tests damage it."""
    data = path.read_bytes()
    demos = m.takefile.read_take(path).header["metadata"]["demonstrations"]
    kept = len(demos) // 2
    between = (demos[kept - 1]["t_record_stop_ns"] + demos[kept]["t_record_start_ns"]) // 2
    start, end, _t = next(r for r in sample_records(data, m.takefile) if r[2] > between)
    return data, demos, kept, start, end


def _actions(prefix):
    return sorted((a for a in bpy.data.actions if a.name.startswith(prefix)), key=lambda a: a.name)


def check_demonstrations(actions, demos, fps=30):
    for action, demo in zip(actions, demos):
        length = (demo["t_record_stop_ns"] - demo["t_record_start_ns"]) * fps / NS
        assert abs(action.frame_range[1] - (1 + length)) <= 1.5, action.name


def test_a_take_cut_inside_a_record_gives_back_every_demonstration_before_the_cut(rig, pointing, m, tmp_path):
    data, demos, kept, start, end = damage_point(m, pointing)
    cut = tmp_path / "crashed.dbtake"
    cut.write_bytes(data[:start + (end - start) // 2])  # the power went out mid-record
    session = m.capture.run_take(bpy.context, rig, str(cut))
    actions = _actions("crashed_")
    assert len(actions) >= kept and session.takes[:kept] == [a.name for a in actions[:kept]]
    check_demonstrations(actions[:kept], demos[:kept])
    warnings = [text for level, text in session.pop_messages() if level == "WARNING"]
    assert any(str(cut) in text and f"at byte {start}" in text and "truncated" in text for text in warnings)
    # the operator a user runs takes the same take and finishes
    for action in actions:
        bpy.data.actions.remove(action)
    assert bpy.ops.demoblend.stream(take=str(cut)) == {"FINISHED"}
    assert len(_actions("crashed_")) >= kept


def test_a_flipped_byte_loses_one_sample_not_the_take(rig, pointing, m, tmp_path):
    data, demos, kept, start, _end = damage_point(m, pointing)
    flipped = bytearray(data)
    flipped[start + 20] ^= 0x10  # inside one sample record, between two demonstrations
    path = tmp_path / "flipped.dbtake"
    path.write_bytes(bytes(flipped))
    take = m.takefile.read_take(path)
    (damage,) = take.damage
    assert damage.kind == m.takefile.DamageKind.CRC_MISMATCH and damage.offset == start
    assert len(take.samples) == len(m.takefile.read_take(pointing).samples) - 1
    assert bpy.ops.demoblend.stream(take=str(path)) == {"FINISHED"}
    actions = _actions("flipped_")
    assert len(actions) == len(demos)  # every demonstration, before and after the damage
    check_demonstrations(actions, demos)


def test_a_take_path_that_is_a_fifo_or_a_folder_is_refused_with_what_it_is(rig, tmp_path):
    fifo = tmp_path / "live.dbtake"
    os.mkfifo(fifo)
    with pytest.raises(RuntimeError, match=r"live.dbtake is a named pipe \(FIFO\), not a take file"):
        bpy.ops.demoblend.stream(take=str(fifo))
    with pytest.raises(RuntimeError, match="is a directory, not a take file"):
        bpy.ops.demoblend.stream(take=str(tmp_path))
    with pytest.raises(RuntimeError, match="missing.dbtake does not exist"):
        bpy.ops.demoblend.stream(take=str(tmp_path / "missing.dbtake"))


def test_a_header_field_of_the_wrong_type_is_refused_naming_file_and_field(rig, pointing, m, tmp_path):
    import json
    import zlib
    data = pointing.read_bytes()
    size = m.takefile.PREAMBLE.size
    (length,) = struct.unpack_from("<I", data, size + 1)
    header = json.loads(data[size + 5:size + 5 + length])
    header["sources"] = "vmc"
    body = json.dumps(header).encode()
    head = struct.pack("<cI", b"H", len(body))
    bad = tmp_path / "typed.dbtake"
    bad.write_bytes(data[:size] + head + body + struct.pack("<I", zlib.crc32(body, zlib.crc32(head)))
                    + data[size + 5 + length + 4:])
    with pytest.raises(RuntimeError, match=r"typed.dbtake: take header field 'sources' must be a list of objects"):
        bpy.ops.demoblend.stream(take=str(bad))
