"""OpenIGTLink codec: CRC-64 against its definition and pyigtl's crcmod, every type round-trips and
matches pyigtl's packing byte for byte where pyigtl packs it, and every rejection is named."""

import struct

import numpy as np
import pytest

from trocar.errors import TrocarError, ValidationError
from trocar.io.igtl import (
    CrcError,
    FramingError,
    HeaderError,
    Image,
    MalformedBodyError,
    Message,
    NonRigidTransformError,
    PointItem,
    Points,
    PolyData,
    Position,
    Status,
    String,
    Transform,
    UnknownTypeError,
    crc64,
    crc64_reference,
    decode,
    encode,
    mesh_grid,
)
from trocar.io.igtl._header import timestamp_from_wire, timestamp_to_wire

pyigtl = pytest.importorskip("pyigtl")


def _pose(angle=0.3, t=(10.0, -20.0, 30.5)):
    c, s = np.cos(angle), np.sin(angle)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = t
    return T


def test_crc64_check_value_and_agreement():
    assert crc64(b"123456789") == 0x6C40DF5F0B497347 == crc64_reference(b"123456789")
    crcmod = pytest.importorskip("crcmod")
    f = crcmod.mkCrcFun(0x142F0E1EBA9EA3693, rev=False, initCrc=0, xorOut=0)
    rng = np.random.default_rng(1)
    for n in (0, 1, 7, 8, 9, 15, 16, 17, 48, 1000, 4099):
        d = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert crc64(d) == crc64_reference(d) == f(d), n
    d = rng.integers(0, 256, 100_000, dtype=np.uint8).tobytes()
    assert crc64(d) == f(d)
    assert crc64(d[5000:], crc64(d[:5000])) == crc64(d)  # continuation


def test_timestamp_fraction():
    for t in (0.0, 1.5, 1700000000.123456789, 4294967295.999):
        s, f = timestamp_to_wire(t)
        assert abs(timestamp_from_wire(s, f) - t) <= 2.4e-10 * 2 + 1e-6 * (t > 1e9)
    with pytest.raises(ValidationError, match="timestamp_s"):
        timestamp_to_wire(-1.0)


@pytest.mark.parametrize("version", [1, 2])
def test_transform_matches_pyigtl_bytes(version):
    T = _pose()
    ours = encode(
        Message(
            "NeedleToTracker", Transform(T), 1700000000.5, {"TransformStatus": "OK"} if version == 2 else {}, version
        )
    )
    theirs = pyigtl.TransformMessage(T, timestamp=1700000000.5, device_name="NeedleToTracker")
    theirs.header_version = version
    if version == 2:
        theirs.metadata = {"TransformStatus": "OK"}
    assert ours == theirs.pack()
    m = decode(ours)
    np.testing.assert_allclose(m.content.matrix, T, atol=2e-6)
    assert m.metadata == ({"TransformStatus": "OK"} if version == 2 else {}) and m.header_version == version


def test_string_utf8_round_trip_and_pyigtl_ascii():
    txt = "HOLD — fallback=kinematics µ"
    m = decode(encode(Message("ControllerState", String(txt))))
    assert m.content.text == txt
    assert (
        encode(Message("S", String("ENABLED"), 2.0))
        == pyigtl.StringMessage("ENABLED", timestamp=2.0, device_name="S").pack()
    )
    # whatever pyigtl raises: pyigtl cannot send non-ASCII text (its encode_text catches the wrong error)
    with pytest.raises(Exception):  # noqa: B017
        pyigtl.StringMessage(txt, device_name="S").pack()


def test_image_round_trip_and_pyigtl_decodes_ours():
    rgb = np.random.default_rng(2).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    M = np.diag([0.5, 0.5, 1.0, 1.0])
    M[:3, 3] = [1.0, 2.0, 3.0]
    raw = encode(Message("Video", Image.from_array(rgb, M)))
    m = decode(raw)
    np.testing.assert_array_equal(m.content.pixels[0], rgb)
    np.testing.assert_allclose(m.content.ijk_to_world, M, atol=1e-6)
    h = pyigtl.MessageBase.parse_header(raw[:58])
    p = pyigtl.ImageMessage()
    p.unpack(h, raw[58:])
    np.testing.assert_array_equal(p.image, rgb[None])
    np.testing.assert_allclose(p.ijk_to_world_matrix, M, atol=1e-6)
    # and theirs decodes here (volume, int16)
    vol = np.arange(2 * 3 * 4, dtype=np.int16).reshape(2, 3, 4)
    m2 = decode(pyigtl.ImageMessage(vol, device_name="Vol").pack())
    np.testing.assert_array_equal(m2.content.pixels[..., 0], vol)


def test_points_position_status_polydata_round_trip():
    items = (
        PointItem("Entry", np.array([1.0, 2.0, 3.0]), "Targets", (255, 0, 0, 255), 2.0),
        PointItem("Goal", np.array([-1.0, 0, 9.5])),
    )
    m = decode(encode(Message("Targets", Points(items))))
    assert [i.name for i in m.content.items] == ["Entry", "Goal"] and m.content.items[0].rgba == (255, 0, 0, 255)
    np.testing.assert_allclose(m.content.items[1].position, [-1.0, 0, 9.5])
    pp = pyigtl.PointMessage()
    raw = encode(Message("Targets", Points(items)))
    pp.unpack(pyigtl.MessageBase.parse_header(raw[:58]), raw[58:])
    assert pp.names == ["Entry", "Goal"]

    pos = decode(encode(Message("P", Position(np.array([1.0, 2, 3]), np.array([0, 0, np.sin(0.2), np.cos(0.2)])))))
    np.testing.assert_allclose(pos.content.quaternion_xyzw[2:], [np.sin(0.2), np.cos(0.2)], atol=1e-7)

    st = decode(encode(Message("Tracker", Status(13, -5, "NOT_READY", "waiting for tools"), header_version=2)))
    assert (st.content.code_name, st.content.subcode, st.content.text) == ("NOT_READY", -5, "waiting for tools")

    G = np.stack(np.meshgrid(np.arange(4.0), np.arange(3.0)), -1)
    G = np.concatenate([G, np.zeros((3, 4, 1))], -1)
    P, tri = mesh_grid(G)
    assert tri.shape == (2 * 3 * 2, 3)
    pd = decode(encode(Message("TrackedSurface", PolyData.from_triangles(P, tri)))).content
    np.testing.assert_array_equal(pd.triangles, tri)
    np.testing.assert_allclose(pd.points, P)


def test_pyigtl_polydata_receive_is_broken_ours_reads_its_packing():
    P = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    raw = pyigtl.PolyDataMessage(points=P, polygons=np.array([3, 0, 1, 2]), device_name="M").pack()
    pd = decode(raw).content
    np.testing.assert_array_equal(pd.triangles, [[0, 1, 2]])
    p = pyigtl.PolyDataMessage()
    with pytest.raises(TypeError):  # pyigtl 0.3.4 indexes a struct.Struct: POLYDATA cannot be received there
        p.unpack(pyigtl.MessageBase.parse_header(raw[:58]), raw[58:])


def _raw(T=None, dev="X"):
    return bytearray(encode(Message(dev, Transform(_pose() if T is None else T))))


def test_rejections_are_named():
    raw = _raw()
    raw[-1] ^= 1
    with pytest.raises(CrcError, match="CRC-64"):
        decode(bytes(raw))
    raw = _raw()
    raw[2:14] = b"NOSUCHTYPE\0\0"
    with pytest.raises(UnknownTypeError, match="NOSUCHTYPE"):
        decode(bytes(raw))
    with pytest.raises(HeaderError, match="58-byte header"):
        decode(bytes(_raw()[:30]))
    raw = _raw()
    raw[0:2] = b"\x00\x07"
    with pytest.raises(HeaderError, match="version"):
        decode(bytes(raw))
    big = bytes(_raw()[:42]) + struct.pack(">QQ", 4 * 1024**3, 0)
    with pytest.raises(FramingError, match="4294967296"):
        decode(big)
    T = _pose()
    T[:3, :3] *= 1.01
    with pytest.raises(NonRigidTransformError, match="orthonormal"):
        decode(bytes(_raw(T)))
    with pytest.raises(ValidationError, match="finite"):  # we never send one
        encode(Message("X", Transform(np.full((4, 4), np.nan))))
    raw = _raw()
    struct.pack_into(">f", raw, 58 + 36, float("nan"))  # TX
    struct.pack_into(">Q", raw, 50, crc64(bytes(raw[58:])))
    with pytest.raises(NonRigidTransformError, match="finite"):
        decode(bytes(raw))
    refl = _pose()
    refl[:3, 2] *= -1
    with pytest.raises(NonRigidTransformError, match="reflection"):
        decode(bytes(_raw(refl)))
    assert decode(bytes(_raw(refl)), rigid_atol=None).content.matrix[2, 2] == -1  # the check can be switched off
    for exc in (CrcError, FramingError, MalformedBodyError):
        assert issubclass(exc, TrocarError) and issubclass(exc, ValueError)


def test_malformed_bodies():
    img = bytearray(encode(Message("I", Image.from_array(np.zeros((4, 4), np.uint8)))))
    # announce a 60000 x 60000 image in a 16-pixel body: refused without allocating it
    struct.pack_into(">3H", img, 58 + 6, 60000, 60000, 1)
    struct.pack_into(">3H", img, 58 + 6 + 6 + 48 + 6, 60000, 60000, 1)
    body = bytes(img[58:])
    struct.pack_into(">Q", img, 50, crc64(body))
    with pytest.raises(MalformedBodyError, match="pixel bytes"):
        decode(bytes(img))
    s = encode(Message("S", String("abc")))
    bad = bytearray(s)
    bad[58 + 4] = 0xFF  # not ASCII
    struct.pack_into(">Q", bad, 50, crc64(bytes(bad[58:])))
    with pytest.raises(MalformedBodyError, match="ASCII"):
        decode(bytes(bad))
    v2 = bytearray(encode(Message("X", Transform(_pose()), metadata={"a": "b"}, header_version=2)))
    struct.pack_into(">I", v2, 58 + 4, 10_000)  # metadata larger than the body
    struct.pack_into(">Q", v2, 50, crc64(bytes(v2[58:])))
    with pytest.raises(MalformedBodyError, match="extended header"):
        decode(bytes(v2))


def test_encode_validates():
    with pytest.raises(ValidationError, match="at most 20 bytes"):
        encode(Message("A" * 21, Transform(np.eye(4))))
    with pytest.raises(ValidationError, match="header_version 2"):
        encode(Message("A", Transform(np.eye(4)), metadata={"k": "v"}))
    with pytest.raises(ValidationError, match="matrix"):
        encode(Message("A", Transform(np.eye(3))))


def test_polydata_indices_are_checked_and_mesh_grid_skips_holes():
    raw = bytearray(encode(Message("M", PolyData.from_triangles(np.eye(3), [[0, 1, 2]]))))
    struct.pack_into(">I", raw, 58 + 40 + 36 + 4 + 8, 7)  # third index of the triangle -> 7 (3 points)
    struct.pack_into(">Q", raw, 50, crc64(bytes(raw[58:])))
    with pytest.raises(MalformedBodyError, match="index is beyond npoints"):
        decode(bytes(raw))
    G = np.zeros((3, 3, 3))
    G[..., 0], G[..., 1] = np.meshgrid(np.arange(3.0), np.arange(3.0))
    G[1, 1] = np.nan  # the centre point is lost: 6 of the 8 triangles use it (diagonals run top-right to bottom-left)
    P, tri = mesh_grid(G)
    assert P.shape == (9, 3) and np.all(np.isfinite(P)) and len(tri) == 2 and not np.any(tri == 4)
    G[1, 1] = [1.0, 1.0, 0.0]
    G[0, 0] = np.nan
    assert len(mesh_grid(G)[1]) == 8 - 1  # only the corner cell's first triangle uses point 0
    with pytest.raises(ValidationError, match="points_grid"):
        mesh_grid(np.zeros((1, 5, 3)))


def test_image_subvolume_round_trip():
    vol = np.arange(4 * 3 * 2, dtype=np.float32).reshape(2, 3, 4, 1)
    img = Image(vol, np.eye(4), "LPS", size_ijk=(8, 6, 2), subvolume_offset=(4, 3, 0))
    m = decode(encode(Message("Vol", img))).content
    assert m.size_ijk == (8, 6, 2) and m.subvolume_offset == (4, 3, 0) and m.coordinate_system == "LPS"
    np.testing.assert_array_equal(m.pixels, vol)
    np.testing.assert_allclose(m.ijk_to_world, np.eye(4), atol=1e-6)
