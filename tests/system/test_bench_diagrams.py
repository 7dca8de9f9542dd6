"""The migrated benches as diagrams: wiring, reset replays the first run, and each block's declared rate."""

import numpy as np
import pytest

from trocar.sim import cooperative as C
from trocar.sim.demo import DemoConfig, build_demo_diagram, default_targets
from trocar.system import SimulatedClock, WiringError


@pytest.mark.parametrize("fixture", [True, False])
def test_cooperative_diagram_reset_replays_the_trial_with_its_shared_generator(fixture):
    bench = C.make_cooperative_bench("alignment", "concave", np.random.default_rng(8), fixture=fixture)
    d = C.build_cooperative_diagram(bench)
    clock = SimulatedClock(d, bench.rate_hz)
    clock.run(1.0)
    first = d.system("record").arrays()
    assert len(first["t_s"]) == 100
    clock.reset()
    clock.run(1.0)
    again = d.system("record").arrays()
    for key in first:
        assert np.array_equal(first[key], again[key]), key
    ref = C.run_cooperative_task("alignment", "concave", np.random.default_rng(8), fixture=fixture, duration_s=0.99)
    assert np.array_equal(ref.p_tip_world, first["p_tip_world"])


def test_cooperative_diagram_names_and_order():
    bench = C.make_cooperative_bench("targeting", "plane", np.random.default_rng(0))
    d = C.build_cooperative_diagram(bench)
    assert d.names == ("record", "goal", "operator", "sensor", "vision", "controller", "robot")
    assert all(d.rate_hz(n) == 100.0 for n in d.names)
    free = C.build_cooperative_diagram(
        C.make_cooperative_bench("targeting", "plane", np.random.default_rng(0), fixture=False)
    )
    assert "vision" not in free.names


def test_demo_diagram_rates_and_step_counts():
    cfg = DemoConfig(dwell_s=0.5)
    d = build_demo_diagram(np.random.default_rng(0), default_targets(), cfg)
    SimulatedClock(d, cfg.servo_rate_hz).run(1.0)
    assert d.steps_of("plant") == 1000 and d.steps_of("controller") == 100 and d.steps_of("recorder") == 100
    rec = d.system("recorder").arrays()
    assert list(rec)[:3] == ["t_s", "target_index", "p_tip_desired_x_m"]
    assert rec["target_index"][0] == 0 and rec["target_index"][-1] == 1  # 0.5 s dwell: target 1 from t = 0.5 s


def test_a_miswired_bench_fails_at_build_naming_both_ends():
    bench = C.make_cooperative_bench("targeting", "plane", np.random.default_rng(0))
    from trocar.system import DiagramBuilder

    b = DiagramBuilder()
    b.add("vision", bench.vision)
    b.add("robot", bench.robot)
    b.connect("vision.t_capture_s", "robot.v_world")
    with pytest.raises(
        WiringError, match=r"vision.t_capture_s -> robot.v_world: output type float does not fit input type ndarray"
    ):
        b.build()
