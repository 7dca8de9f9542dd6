"""CRTK over OpenIGTLink (trocar.io.igtl.CrtkCodec): each command's message type, layout, unit and frame, as
sawOpenIGTLink maps them; both directions; what does not fit the command is refused, naming the device."""

import struct

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.geometry import matrix_from_axis_angle
from trocar.io.igtl import (
    CRTK_COMMANDS,
    TOKEN_KEY,
    CrtkCodec,
    CrtkDevices,
    MalformedBodyError,
    Message,
    NDArray,
    Sensor,
    String,
    Transform,
    Unit,
    UnitsError,
    crc64,
    decode,
    encode,
)
from trocar.system import JointState, StampedPose, StampedTwist, StampedWrench

ALL = list(CRTK_COMMANDS)


def _T_world_base():
    T = np.eye(4)
    T[:3, :3] = matrix_from_axis_angle([0.0, 0.0, 1.0], np.pi / 2)  # base x is world y
    T[:3, 3] = [0.1, -0.2, 0.3]
    return T


def _wire(msg: Message) -> Message:
    return decode(encode(msg))


def test_namespace_devices_are_sawopenigtlinks_names():
    d = CrtkDevices.namespace("arm", ALL)
    assert d.measured_js == "arm/measured_js" and d.servo_cv == "arm/servo_cv" and d.commands == tuple(ALL)
    assert d.command_of("arm/servo_jf") == "servo_jf" and d.command_of("WristToTracker") is None
    h = CrtkDevices.namespace("haptic", ["measured_js", "servo_jf"])
    assert h.commands == ("measured_js", "servo_jf") and h.measured_cp is None
    assert CrtkDevices().commands == ("measured_cp", "servo_cp") and CrtkDevices().measured_cp == "WristToTracker"


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: CrtkDevices.namespace("cooperative", ["measured_cf"]), "1-20 bytes"),
        (lambda: CrtkDevices.namespace("a/b", ["measured_cf"]), "without '/'"),
        (lambda: CrtkDevices.namespace("arm", ["servo_xx"]), "commands among"),
        (lambda: CrtkDevices(measured_cp="X", servo_cp="X"), "one device per command"),
        (lambda: CrtkCodec(CrtkDevices(), joint_units=("deg",)), "joint_units each in"),
        (lambda: CrtkCodec("arm"), "a CrtkDevices"),
    ],
)
def test_bad_device_maps_are_refused(make, match):
    with pytest.raises(ValidationError, match=match):
        make()


def test_poses_travel_in_mm_in_the_base_frame_with_transform_status():
    codec = CrtkCodec(CrtkDevices.namespace("arm", ["measured_cp", "servo_cp"]), T_world_base=_T_world_base())
    T_world = np.eye(4)
    T_world[:3, 3] = [0.15, -0.15, 0.32]
    m = codec.measured_cp(T_world, timestamp_s=12.5)
    assert m.device_name == "arm/measured_cp" and m.header_version == 2 and m.metadata == {"TransformStatus": "OK"}
    np.testing.assert_allclose(m.content.matrix[:3, 3], [50.0, -50.0, 20.0])  # base frame, mm
    got = codec.decode(_wire(m), 7.0)
    assert got.command == "measured_cp" and got.timestamp_s == 12.5 and isinstance(got.value, StampedPose)
    np.testing.assert_allclose(got.value.T_world_tool, T_world, atol=1e-6)
    cmd = codec.servo_cp(T_world, token="abc")
    assert cmd.metadata == {"TransformStatus": "OK", TOKEN_KEY: "abc"} and cmd.device_name == "arm/servo_cp"
    np.testing.assert_allclose(codec.decode(_wire(cmd), 1.0).value.T_world_tool, T_world, atol=1e-6)


def test_joint_state_is_sawopenigtlinks_ndarray_with_flags():
    codec = CrtkCodec(CrtkDevices.namespace("haptic", ["measured_js"]), joint_units=("rad", "rad", "m"))
    m = codec.measured_js([0.1, -0.2, 0.003], [np.nan, 1.0, 2.0], None, timestamp_s=3.0)
    a = m.content.array
    assert isinstance(m.content, NDArray) and a.shape == (6, 3) and a.dtype == np.float64
    np.testing.assert_array_equal(a, [[1, 1, 1], [0.1, -0.2, 0.003], [0, 1, 1], [0, 1, 2], [0, 0, 0], [0, 0, 0]])
    js = codec.decode(_wire(m), 4.0).value
    assert isinstance(js, JointState) and js.t_s == 4.0 and js.valid
    np.testing.assert_array_equal(js.position, [0.1, -0.2, 0.003])
    assert np.isnan(js.velocity[0]) and js.velocity[1:].tolist() == [1.0, 2.0] and np.isnan(js.effort).all()


def test_joint_vectors_carry_the_joints_unit_and_a_prefix_is_converted():
    codec = CrtkCodec(CrtkDevices.namespace("haptic", ["servo_jp", "servo_jf"]), joint_units=("rad",) * 3)
    m = codec.servo_jf([0.01, -0.02, 0.03], token="t")
    assert m.content.unit == Unit.parse("N*m") and m.header_version == 2 and m.metadata == {TOKEN_KEY: "t"}
    assert codec.servo_jp([0.0, 0.1, 0.2]).content.unit == Unit.parse("rad")
    np.testing.assert_array_equal(codec.decode(_wire(m), 1.0).value.effort, [0.01, -0.02, 0.03])
    milli = Message("haptic/servo_jf", Sensor(np.array([10.0, -20.0, 30.0]), Unit.parse("mN*m")))
    np.testing.assert_allclose(codec.decode(_wire(milli), 1.0).value.effort, [0.01, -0.02, 0.03])
    none = Message("haptic/servo_jf", Sensor(np.array([1.0, 2.0, 3.0])))  # sawOpenIGTLink: no unit, SI
    assert codec.decode(_wire(none), 1.0).value.effort.tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(UnitsError, match=r"no unit or N\*m on 'haptic/servo_jf', got unit N"):
        codec.decode(_wire(Message("haptic/servo_jf", Sensor(np.ones(3), Unit.parse("N")))), 1.0)
    mixed = CrtkCodec(CrtkDevices.namespace("arm", ["servo_jf"]), joint_units=("rad", "m"))
    assert mixed.servo_jf([1.0, 2.0]).content.unit == Unit()  # N*m and N: no common unit
    prismatic = CrtkCodec(CrtkDevices.namespace("arm", ["servo_jf"]), joint_units=("m", "m"))
    assert prismatic.servo_jf([1.0, 2.0]).content.unit == Unit.parse("N")


def test_wrench_and_twist_are_six_values_without_unit_rotated_into_the_world():
    codec = CrtkCodec(CrtkDevices.namespace("arm", ALL), T_world_base=_T_world_base())
    m = codec.measured_cf([0.0, 2.0, 0.0], [0.0, 0.0, 0.5], timestamp_s=1.0)  # world y is base x
    assert m.content.unit == Unit() and m.content.values.tolist() == pytest.approx([2.0, 0, 0, 0, 0, 0.5])
    w = codec.decode(_wire(m), 2.0).value
    assert isinstance(w, StampedWrench) and w.t_s == 2.0
    np.testing.assert_allclose(w.wrench, [0, 2.0, 0, 0, 0, 0.5], atol=1e-15)
    tw = codec.decode(_wire(codec.servo_cv([0.01, 0.0, 0.0], [0.0, 0.0, 0.2], token="t")), 1.0)
    assert tw.command == "servo_cv" and isinstance(tw.value, StampedTwist)
    np.testing.assert_allclose(tw.value.twist, [0.01, 0, 0, 0, 0, 0.2], atol=1e-15)
    cf = codec.decode(_wire(codec.servo_cf([1.0, 2.0, 3.0], [0.0, 0.0, 0.0])), 1.0)
    assert cf.command == "servo_cf" and cf.value.force_world_n.tolist() == pytest.approx([1.0, 2.0, 3.0])
    with pytest.raises(UnitsError, match="no unit .SI values in the stated order. on 'arm/measured_cf'"):
        codec.decode(_wire(Message("arm/measured_cf", Sensor(np.ones(6), Unit.parse("N")))), 1.0)


@pytest.mark.parametrize(
    "message, match",
    [
        (Message("arm/measured_cf", Sensor(np.ones(5))), "SENSOR of 6 values on 'arm/measured_cf', got 5"),
        (Message("arm/measured_cf", String("1 2 3 4 5 6")), "SENSOR on 'arm/measured_cf', got STRING"),
        (Message("arm/servo_jf", Sensor(np.ones(3))), "SENSOR of 2 values on 'arm/servo_jf', got 3"),
        (Message("arm/measured_js", NDArray(np.zeros((6, 3)))), r"shape \(6, 2\) on 'arm/measured_js'"),
        (Message("arm/measured_js", NDArray(np.zeros((6, 2), np.int32))), "float NDARRAY"),
        (Message("arm/measured_js", NDArray(np.full((6, 2), 0.5))), "flags 0 or 1"),
        (Message("arm/measured_cp", Sensor(np.ones(6))), "TRANSFORM on 'arm/measured_cp', got SENSOR"),
    ],
)
def test_what_does_not_fit_the_command_is_malformed(message, match):
    codec = CrtkCodec(CrtkDevices.namespace("arm", ALL), joint_units=("rad", "rad"))
    with pytest.raises(MalformedBodyError, match=match):
        codec.decode(_wire(message), 1.0)


def test_a_flagged_non_finite_joint_value_is_malformed():
    codec = CrtkCodec(CrtkDevices.namespace("arm", ["measured_js"]), joint_units=("rad",))
    raw = bytearray(encode(codec.measured_js([0.5])))
    content = 58 + 12  # header, extended header (version 2)
    struct.pack_into(">d", raw, content + 2 + 4 + 8, float("nan"))  # row 1 (position), flag row 0 says measured
    struct.pack_into(">Q", raw, 50, crc64(bytes(raw[58:])))
    with pytest.raises(MalformedBodyError, match="finite joint values where flagged"):
        codec.decode(decode(bytes(raw)), 1.0)


def test_other_devices_are_not_crtk_and_commands_validate_their_values():
    codec = CrtkCodec(CrtkDevices.namespace("arm", ALL), joint_units=("rad", "rad"))
    assert codec.decode(Message("TipToTracker", Transform(np.eye(4))), 1.0) is None
    with pytest.raises(ValidationError, match=r"effort with shape \(2,\)"):
        codec.servo_jf([1.0, 2.0, 3.0])
    with pytest.raises(ValidationError, match="v_world_m_s to be finite"):
        codec.servo_cv([np.nan, 0, 0], [0, 0, 0])
    with pytest.raises(ValidationError, match="velocity with shape"):
        codec.measured_js([0.0, 0.0], [0.0, np.inf])
    with pytest.raises(ValidationError, match="a device for servo_cv"):
        CrtkCodec(CrtkDevices()).servo_cv([0, 0, 0], [0, 0, 0])
