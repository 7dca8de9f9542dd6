"""OpenIGTLink for trocar: trackers in from PLUS, the scene out to 3D Slicer, record and replay.

The codec (:func:`encode`, :func:`decode`, the content classes) is pure and needs nothing beyond
numpy and numba (the CRC-64 is compiled). The transport (:class:`IgtlClient`, :class:`IgtlServer`)
uses only the standard library (``selectors``, ``socket``). pyigtl (the ``igtl`` extra) is the
independent peer of the interoperability tests and benchmarks, not a runtime dependency; MCAP
recording needs the ``mcap`` package (also in the ``igtl`` extra).

See ``docs/openigtlink.md``: device names, units (mm on the wire, metres inside), frames,
what 3D Slicer shows, how to connect PLUS and Slicer, and how CRTK's commands travel (:class:`CrtkCodec`: poses as
TRANSFORM, joint states as NDARRAY, joint vectors, wrenches and twists as SENSOR, as the dVRK's sawOpenIGTLink).
"""

from trocar.io.igtl._address import DEFAULT_PORT, parse_connect, parse_serve
from trocar.io.igtl._authority import (
    AUTHORITY_PROTOCOL,
    DEFAULT_COMMAND_DEVICE,
    TOKEN_KEY,
    CommandAuthority,
    Holder,
)
from trocar.io.igtl._client import IgtlClient
from trocar.io.igtl._codec import CONTENT_TYPES, DEFAULT_MAX_BODY_BYTES, Message, decode, decode_body, encode
from trocar.io.igtl._content import (
    DEFAULT_RIGID_ATOL,
    STATUS_CODES,
    PointItem,
    Points,
    Position,
    RawContent,
    Status,
    String,
    Transform,
)
from trocar.io.igtl._crc import crc64, crc64_reference
from trocar.io.igtl._crtk import CRTK_COMMANDS, CrtkCodec, CrtkDevices, CrtkValue
from trocar.io.igtl._endpoint import Connection, Endpoint, Received, dead_peer_timeout_s
from trocar.io.igtl._errors import (
    CrcError,
    FramingError,
    HeaderError,
    IgtlError,
    MalformedBodyError,
    NonRigidTransformError,
    UnitsError,
    UnknownTypeError,
)
from trocar.io.igtl._framing import Frame, FrameParser
from trocar.io.igtl._header import HEADER_SIZE, Header, unpack_header
from trocar.io.igtl._image import Image
from trocar.io.igtl._ndarray import NDARRAY_TYPES, NDArray
from trocar.io.igtl._polydata import PolyData, mesh_grid, mesh_points
from trocar.io.igtl._robot import IgtlRobot
from trocar.io.igtl._scene import PLUS_PORT, SCENE_PORT, SLICER_PORT, IgtlScenePublisher, open_scene_publisher
from trocar.io.igtl._sensor import Sensor
from trocar.io.igtl._tracker import IgtlTrackerSource, TrackerSample
from trocar.io.igtl._tracker_frame import TrackerFrame, TrackerFrameSource
from trocar.io.igtl._unit import Unit

__all__ = [
    "IgtlRobot",
    "CrtkDevices",
    "CrtkCodec",
    "CrtkValue",
    "CRTK_COMMANDS",
    "CommandAuthority",
    "Holder",
    "AUTHORITY_PROTOCOL",
    "DEFAULT_COMMAND_DEVICE",
    "TOKEN_KEY",
    "DEFAULT_PORT",
    "parse_connect",
    "parse_serve",
    "IgtlClient",
    "IgtlServer",
    "Endpoint",
    "Connection",
    "Received",
    "dead_peer_timeout_s",
    "Message",
    "encode",
    "decode",
    "decode_body",
    "CONTENT_TYPES",
    "DEFAULT_MAX_BODY_BYTES",
    "Transform",
    "Position",
    "PointItem",
    "Points",
    "String",
    "Status",
    "Image",
    "PolyData",
    "Sensor",
    "NDArray",
    "NDARRAY_TYPES",
    "Unit",
    "RawContent",
    "STATUS_CODES",
    "DEFAULT_RIGID_ATOL",
    "mesh_grid",
    "crc64",
    "crc64_reference",
    "Frame",
    "FrameParser",
    "HEADER_SIZE",
    "Header",
    "unpack_header",
    "IgtlError",
    "FramingError",
    "HeaderError",
    "CrcError",
    "UnknownTypeError",
    "MalformedBodyError",
    "NonRigidTransformError",
    "UnitsError",
    "IgtlTrackerSource",
    "TrackerSample",
    "TrackerFrame",
    "TrackerFrameSource",
    "IgtlScenePublisher",
    "open_scene_publisher",
    "PLUS_PORT",
    "SLICER_PORT",
    "SCENE_PORT",
    "mesh_points",
]

from trocar.io.igtl._server import IgtlServer  # noqa: E402
