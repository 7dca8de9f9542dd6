"""Runner overhead and executor speed-up.

- 10,000 no-op trials through the local process pool (issue target: under 10 s);
- 200 CPU-bound trials in-process vs on a Dask LocalCluster with 2 workers (target: >= 1.6x).

Run: ``.venv/bin/python -m pytest benchmarks/bench_runner.py -s``
"""

import time

from trocar.runner import run_study


def test_ten_thousand_noop_trials_through_the_pool(tmp_path, benchmark, ratios):
    def go():
        out = tmp_path / f"noop-{time.perf_counter_ns()}"
        return run_study("trocar.runner._selftest:NOOP", out, executor="pool", workers=2, options={"n": 10_000})

    result = benchmark.pedantic(go, rounds=1, iterations=1)
    assert result.total == 10_000 and result.failed == 0
    median, _ = ratios.record("10k no-op trials (pool)", "ours", benchmark)
    print(f"\n10,000 no-op trials through the pool: {median:.2f} s (target < 10 s)")


def test_dask_local_cluster_speedup_over_in_process(tmp_path, benchmark, ratios):
    """200 CPU-bound trials (~90 ms each): in-process vs a running 2-worker LocalCluster
    (``--scheduler``), and vs ``--cluster local`` including the cluster's start-up."""
    from distributed import LocalCluster

    opts = {"n": 200, "work": 50000}
    t0 = time.perf_counter()
    a = run_study("trocar.runner._selftest:CPU", tmp_path / "inproc", executor="inprocess", options=opts)
    t_in = time.perf_counter() - t0
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        result = benchmark.pedantic(
            lambda: run_study(
                "trocar.runner._selftest:CPU",
                tmp_path / f"dask-{time.perf_counter_ns()}",
                executor="dask",
                scheduler=cluster.scheduler_address,
                options=opts,
            ),
            rounds=1,
            iterations=1,
        )
    t_dask = benchmark.stats.stats.median
    t0 = time.perf_counter()
    run_study("trocar.runner._selftest:CPU", tmp_path / "dask-local", executor="dask", workers=2, options=opts)
    t_local = time.perf_counter() - t0
    assert result.summary == a.summary
    print(
        f"\n200 CPU-bound trials: in-process {t_in:.2f} s; running LocalCluster (2 workers) {t_dask:.2f} s, speed-up x{t_in / t_dask:.2f} (target >= 1.6); --cluster local incl. start-up {t_local:.2f} s, x{t_in / t_local:.2f}"
    )
    group = "200 CPU trials: in-process (reference) vs Dask LocalCluster 2 workers (ours)"
    ratios.rows.setdefault(group, {})["reference"] = (t_in, t_in)
    ratios.record(group, "ours", benchmark)
