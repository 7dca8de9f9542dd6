"""The synthetic subject of the flexion protocol (II-G) as a leaf system: ports, reset, NaN."""

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.sim.flexion.operator import MasterPosition, SeenTip, SyntheticSubject, check_subject, sample_traits
from trocar.sim.flexion.plant import BenchConfig, BenchGeometry
from trocar.system import DiagramBuilder, FunctionSource, SimulatedClock

GEO = BenchGeometry.from_config(BenchConfig())


def _subject(seed=0, rate_hz=144.0):
    return SyntheticSubject(
        sample_traits(np.random.default_rng(seed)),
        np.random.default_rng(seed + 100),
        surface_center=GEO.surface_center,
        normal_out=GEO.normal_out,
        e_lateral=GEO.e_lateral,
        e_vertical=GEO.e_vertical,
        rate_hz=rate_hz,
    )


def _run(sub, n=144 * 3):
    tips = GEO.surface_center + 1e-3 * np.sin(np.arange(n)[:, None] / np.array([30.0, 50.0, 70.0]))
    return np.array([sub.step(k / 144.0, SeenTip(tips[k])).p_master_world for k in range(n)])


def test_reset_repeats_the_first_run_bitwise_and_matches_a_fresh_subject():
    sub = _subject()
    assert sub.rate_hz == 144.0 and sub.input_type() is SeenTip and sub.output_type() is MasterPosition
    assert np.isnan(sub.initial_output().p_master_world).all()
    first = _run(sub)
    sub.reset()
    again = _run(sub)
    fresh = _run(_subject())
    assert np.array_equal(first, again) and np.array_equal(first, fresh)
    assert np.ptp(first, axis=0).max() > 1e-3  # it moved: the state mattered


def test_a_nan_seen_tip_propagates_into_the_master_after_the_reaction_delay():
    sub = _subject()
    _run(sub, 144)
    outs = [sub.step(1.0 + k / 144.0, SeenTip(np.full(3, np.nan))).p_master_world for k in range(sub.delay_n + 1)]
    assert np.isfinite(outs[0]).all() and np.isnan(outs[-1]).any()


def test_the_subject_is_added_to_a_diagram_as_it_is():
    sub = _subject()
    b = DiagramBuilder()
    b.add("monitor", FunctionSource(lambda t: SeenTip(GEO.surface_center), SeenTip, rate_hz=144.0))
    b.add("subject", sub)
    b.connect("monitor", "subject")
    d = b.build()
    SimulatedClock(d, 144.0).run(1.0)
    ref = _subject()
    expected = [ref.step(k / 144.0, SeenTip(GEO.surface_center)).p_master_world for k in range(144)]
    assert np.array_equal(d.output("subject").p_master_world, expected[-1])


def test_a_bench_takes_a_subject_built_for_its_rate_only():
    sub = _subject(rate_hz=144.0)
    assert check_subject(sub, 144.0) is sub
    with pytest.raises(ValidationError, match="bench's rate_hz = 100 Hz .* subject of rate_hz = 144 Hz"):
        check_subject(sub, 100.0)
    with pytest.raises(ValidationError, match="SyntheticSubject"):
        check_subject(object(), 144.0)
