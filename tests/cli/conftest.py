"""The live-bench tests start `trocar live` and `trocar bench-sim` as processes with their real timeouts.

On a fresh checkout numba's on-disk cache (``cache=True``, in the source tree's ``__pycache__``) is
empty, so each process would compile the rod solver, the flexion fit and Jacobian and the codec's
kernels inside its first ticks: seconds, which a 0.1-0.5 s lost-peer timeout reports as a lost tracker
(a real deployment warms its cache once, as this does). Compiling them once here, in the test process,
with the same argument types as the loops, fills the cache the processes then load in milliseconds.
"""

import numpy as np
import pytest


@pytest.fixture(scope="session", autouse=True)
def _numba_cache_warm():
    from trocar.io.igtl import Message, Transform, decode, encode
    from trocar.sim.flexion.bench import run_flexion_trial
    from trocar.sim.flexion.operator import SyntheticSubject, sample_traits
    from trocar.sim.flexion.plant import BenchConfig, BenchGeometry

    cfg = BenchConfig()
    geo = BenchGeometry.from_config(cfg)
    rng = np.random.default_rng(0)
    for variant in ("flex_track", "straight_track"):  # the rod, the sensors, both controllers' kernels
        subject = SyntheticSubject(
            sample_traits(rng),
            rng,
            surface_center=geo.surface_center,
            normal_out=geo.normal_out,
            e_lateral=geo.e_lateral,
            e_vertical=geo.e_vertical,
        )
        run_flexion_trial(variant, subject, rng, duration_s=0.5, cfg=cfg)
    decode(encode(Message("TipToTracker", Transform(np.eye(4)), 1.0)))  # the codec's TRANSFORM kernel
    yield


@pytest.fixture
def procs():
    """The ``trocar`` processes a test started (``tests.cli.test_live.Proc``), killed at its end whatever happened."""
    started: list = []
    yield started
    for p in started:
        p.kill()
