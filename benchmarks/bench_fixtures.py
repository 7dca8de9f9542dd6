"""One virtual-fixture update (projection + general rule), fast kernel beside a naive pinv version.

Run: ``.venv/bin/python -m pytest benchmarks/bench_fixtures.py`` (add ``-s`` to see the ratio line).
Target (set when the fixtures were written): under 20 us median for one update.
"""

import time

import numpy as np

from trocar.control.fixtures import FixtureGains, SurfaceFollowing, ToolAlignment, guidance_velocity
from trocar.control.fixtures._law import _guidance_kernel
from trocar.geometry import Plane

C, C_TAU, K_D, SCALE = 0.01, 0.0, 0.2, 1e-3


def _alignment_case():
    """The 6 x 4 D of eq. (14), an error with [D] u = 0 and a 6-D generalised wrench."""
    n = np.array([0.0, -0.5, np.sqrt(0.75)])
    fx = ToolAlignment(surface=Plane(n, 0.0), offset_m=3e-3)
    z = np.array([0.1, 0.2, -1.0])
    z /= np.linalg.norm(z)
    D, u, _, _ = fx.geometry(np.array([0.001, 0.002, 0.006]), z)
    f = np.array([0.3, -0.2, -0.5, 0.4, 0.1, -0.2])
    return np.ascontiguousarray(D), u, f


def naive_update(D, u, f, c=C, c_tau=C_TAU, k_d=K_D, scale=SCALE):
    """Reference: eq. (5)-(6) with np.linalg.pinv, eq. (13), eq. (9), and the gain switch."""
    n = f.size
    P = D @ np.linalg.pinv(D)
    d = (1 - k_d) * P @ f + k_d * np.linalg.norm(f) * (np.eye(n) - P) @ u / scale
    Pd = np.outer(d, d) @ np.linalg.pinv(np.outer(d, d)) if np.any(d) else np.zeros((n, n))
    v_pref = Pd @ f
    if u @ v_pref < 0:
        return c * c_tau * f
    return c * (Pd + c_tau * (np.eye(n) - Pd)) @ f


def fast_update(D, u, f):
    return _guidance_kernel(D, u, f, C, C_TAU, K_D, 1.0 / SCALE, True)[0]


CASE = _alignment_case()
_ = fast_update(*CASE)  # compile outside the timed runs


def test_fast_and_naive_agree():
    D, u, f = CASE
    np.testing.assert_allclose(fast_update(D, u, f), naive_update(D, u, f), rtol=0, atol=1e-12)


def test_bench_rule_fast_kernel(benchmark):
    v = benchmark(fast_update, *CASE)
    assert np.all(np.isfinite(v))


def test_bench_rule_validated(benchmark):
    D, u, f = CASE
    res = benchmark(guidance_velocity, D, u, f, c=C, c_tau=C_TAU, k_d=K_D)
    assert np.all(np.isfinite(res.v))


def test_bench_rule_naive_pinv(benchmark):
    v = benchmark(naive_update, *CASE)
    assert np.all(np.isfinite(v))


def test_bench_surface_following_full_update(benchmark):
    fx = SurfaceFollowing(Plane(np.array([0.0, -0.5, np.sqrt(0.75)]), 0.0), gains=FixtureGains())
    p, z, F, tau = np.array([0.001, 0.002, 0.006]), np.array([0.0, 0.0, -1.0]), np.array([0.5, 0.1, -0.3]), np.zeros(3)
    cmd = benchmark(fx.command_unchecked, p, z, F, tau)
    assert cmd.error_m > 0


def _median_us(fn, args, n=2000):
    ts = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn(*args)
        ts[i] = time.perf_counter() - t0
    return float(np.median(ts) * 1e6)


def test_report_ratio(capsys):
    fast = _median_us(fast_update, CASE)
    naive = _median_us(naive_update, CASE)
    with capsys.disabled():
        print(
            f"\nfixture update median: fast kernel {fast:.2f} us, naive pinv {naive:.2f} us, ratio {naive / fast:.1f}x"
        )
    assert fast > 0 and naive > 0
