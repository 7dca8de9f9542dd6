"""The examples shipped for a real bench: the PLUS device set streams every tracker device `trocar live` reads by
default, on PLUS's port, and the example `--geometry` file loads as bench-sim's geometry; pyproject ships both."""

import fnmatch
import tomllib
import xml.etree.ElementTree as ET
from importlib.resources import files
from pathlib import Path

import numpy as np

from trocar.bench import DEVICES, LiveGeometry
from trocar.io.igtl import PLUS_PORT

ROOT = Path(__file__).resolve().parents[2]
XML = files("trocar.io.igtl") / "examples" / "plus_device_set.xml"
GEOMETRY = files("trocar.bench") / "examples" / "bench_geometry.json"


def test_the_plus_device_set_streams_every_tracker_device_live_needs():
    root = ET.fromstring(XML.read_text())
    server = root.find("PlusOpenIGTLinkServer")
    assert int(server.get("ListeningPort")) == PLUS_PORT
    assert server.get("SendValidTransformsOnly") == "false"  # drop-outs arrive with their status
    names = [t.get("Name") for t in server.iter("Transform")]
    assert names == [DEVICES[k] for k in ("tip", "wrist_sensor", "master")]
    # each streamed name is a tool of the output channel (<Id>To<ToolReferenceFrame>) or reached from one
    # through a CoordinateDefinitions transform (StylusTip -> Stylus)
    dev = root.find("DataCollection/Device")
    frame = dev.get("ToolReferenceFrame")
    channel = server.get("OutputChannelId")
    out = {d.get("Id") for c in dev.iter("OutputChannel") if c.get("Id") == channel for d in c.iter("DataSource")}
    tools = {d.get("Id") for d in dev.find("DataSources") if d.get("Type") == "Tool"}
    assert out == tools
    links = {t.get("From"): t.get("To") for t in root.find("CoordinateDefinitions").iter("Transform")}
    for name in names:
        item, to = name.split("To")
        assert to == frame and (item in out or links.get(item) in out), name
    M = np.array(root.find("CoordinateDefinitions/Transform").get("Matrix").split(), dtype=float).reshape(4, 4)
    np.testing.assert_allclose(M[3], [0, 0, 0, 1])


def test_the_example_geometry_loads_as_bench_sims():
    geo = LiveGeometry.from_file(GEOMETRY)
    np.testing.assert_allclose(geo.p_port_world, [0.46, 0, 0])
    np.testing.assert_allclose(geo.surface_center_world, [0.74, 0, 0])
    np.testing.assert_allclose(geo.normal_out_world, [-1, 0, 0])
    assert (geo.wall_depth_m, geo.rod_length_m, geo.tracker_rate_hz) == (0.006, 0.6, 144.0)
    np.testing.assert_allclose(geo.p_wrist_initial_world, [0.135, 0, 0])
    T = np.eye(4)
    T[:3, 3] = [0.1, 0, 0]  # with a registration, mapped into the world
    np.testing.assert_allclose(LiveGeometry.from_file(GEOMETRY, T).p_port_world, [0.56, 0, 0])


def test_pyproject_ships_both_examples():
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    for package, path in [("trocar.io.igtl", XML), ("trocar.bench", GEOMETRY)]:
        rel = Path(str(path)).relative_to(ROOT / "src" / Path(*package.split(".")))
        assert any(fnmatch.fnmatch(str(rel), pat) for pat in data.get(package, [])), (package, rel)
