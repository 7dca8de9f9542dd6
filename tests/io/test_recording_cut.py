"""``McapRecorder`` writes its file out at least every ``flush_interval_s`` (a killed recorder loses at most that
much), and a recording cut anywhere reads back to its last complete chunk, or says in one line why it cannot."""

import time

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.io.igtl import Message, Transform, encode
from trocar.io.igtl._header import HEADER_SIZE, unpack_header

pytest.importorskip("mcap")

from trocar.io.igtl._recording import McapRecorder, open_recording, repair_recording  # noqa: E402


def _frames(n):
    out = []
    for i in range(n):
        T = np.eye(4)
        T[0, 3] = i
        raw = encode(Message("StylusToTracker", Transform(T), 100.0 + i / 144, {"TransformStatus": "OK"}, 2))
        out.append((raw, unpack_header(raw[:HEADER_SIZE])))
    return out


def test_the_header_is_on_disk_at_once_and_a_quiet_stream_is_written_out_by_tick(tmp_path):
    rec = McapRecorder(tmp_path / "r.mcap", flush_interval_s=0.05)
    start = (tmp_path / "r.mcap").stat().st_size
    assert start > 8  # magic and header: a recorder killed now leaves a file that says what it is
    for raw, hdr in _frames(3):
        rec(raw, hdr, time.monotonic_ns(), "peer")
    assert (tmp_path / "r.mcap").stat().st_size == start  # within the interval: still in the chunk
    time.sleep(0.06)
    rec.tick()
    assert rec.chunks == 1 and len(open_recording(tmp_path / "r.mcap").messages) == 3
    rec.close()
    assert open_recording(tmp_path / "r.mcap").complete


def test_a_recording_cut_at_any_byte_reads_its_complete_chunks_or_says_why(tmp_path):
    rec = McapRecorder(tmp_path / "r.mcap")
    frames = _frames(60)
    ends = []
    for k, (raw, hdr) in enumerate(frames):
        rec(raw, hdr, time.monotonic_ns(), "peer")
        if k % 10 == 9:
            rec.flush()
            ends.append(((tmp_path / "r.mcap").stat().st_size, k + 1))
    data = (tmp_path / "r.mcap").read_bytes()
    rec.close()
    cut = tmp_path / "cut.mcap"
    last = 0
    for n in range(0, len(data) + 1, 7):
        cut.write_bytes(data[:n])
        try:
            got = open_recording(cut)
        except ValidationError as exc:
            assert n < 9 and "0 bytes" in str(exc) or "MCAP magic" in str(exc)
            continue
        assert not got.complete and len(got.messages) >= last  # never fewer for a longer file
        assert len(got.messages) >= max([m for size, m in ends if size <= n], default=0)
        last = len(got.messages)
    assert last == 60


def test_repair_keeps_every_cut_original(tmp_path):
    rec = McapRecorder(tmp_path / "recording.mcap")
    for raw, hdr in _frames(5):
        rec(raw, hdr, time.monotonic_ns(), "peer")
    rec.flush()
    data = (tmp_path / "recording.mcap").read_bytes()
    rec.close()
    (tmp_path / "recording.mcap").write_bytes(data)
    (tmp_path / "recording.cut.mcap").write_bytes(b"an older cut original")
    path, kept, n = repair_recording(tmp_path)
    assert n == 5 and kept.name == "recording.cut-2.mcap" and kept.read_bytes() == data
    assert (tmp_path / "recording.cut.mcap").read_bytes() == b"an older cut original"
    assert open_recording(path).complete
    with pytest.raises(ValidationError, match="nothing to do"):
        repair_recording(tmp_path)
