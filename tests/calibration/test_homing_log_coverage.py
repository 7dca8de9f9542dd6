"""Accuracy and uncertainty coverage of ``analyse_log`` over 300 seeded logs of the independent generator.

The numbers this measures are quoted in docs/homing.md; print them with
``.venv/bin/python -m pytest tests/calibration/test_homing_log_coverage.py -q -s``; another range of
seeds with ``TROCAR_SWEEP_LOG_SEEDS=300-1300`` in the environment.
"""

import importlib
import os

import numpy as np

from trocar.calibration.homing import TooFewSamplesError, analyse_log

_lo, _hi = (int(x) for x in os.environ.get("TROCAR_SWEEP_LOG_SEEDS", "0-300").split("-"))
SEEDS = range(_lo, _hi)
N_LOGS = len(SEEDS)


def _run():
    G = importlib.import_module("trocar_test_sweep_logs")
    out = []
    for seed in SEEDS:
        rng = np.random.default_rng(seed)
        spec = G.random_spec(rng)
        log = G.generate(spec, rng)
        rise = min(log["truth"]["rise_samples"])
        try:
            res = analyse_log(
                {k: v for k, v in log.items() if k != "truth"}, units="si" if spec.register == "si" else "raw"
            )
        except TooFewSamplesError:
            assert rise < 5  # refusing a short rise is allowed, nothing else
            out.append((np.nan, np.nan, np.nan, rise, spec.sweeps, 0, np.nan, np.nan))
            continue
        out.append(
            (
                G.home_error_deg(res.home_deg, log["truth"]),
                res.home_sd_deg,
                res.home_uncertainty_deg,
                rise,
                spec.sweeps,
                len(res.contacts),
                float(res.identified),
                res.home_sd_noise_deg,
            )
        )
    return np.array(out, dtype=float)


def test_home_error_and_coverage_over_300_seeded_logs():
    r = _run()
    assert r.shape[0] == N_LOGS
    long_rise = r[:, 3] >= 5  # the condition: the contact rise spans at least 5 samples
    assert long_rise.mean() > 0.95 and (r[long_rise, 5] == r[long_rise, 4]).all()  # every contact found
    err, sd, unc, rise, sweeps, found, ident, sd_noise = r[long_rise].T
    ident = ident.astype(bool)
    a = np.abs(err)
    cover_u = float(np.mean(a <= unc))  # expanded uncertainty (k = 3)
    cover_1 = float(np.mean(a <= sd))
    cover_2 = float(np.mean(a <= 2 * sd))
    within = float(np.mean(a <= 0.3))
    print(
        f"\n{N_LOGS} logs, {int(long_rise.sum())} with rises of >= 5 samples: mean |err| {a.mean():.3f} deg, median {np.median(a):.3f}, 95th pct {np.percentile(a, 95):.3f}, "
        f"max {a.max():.3f}; |err| <= 0.3 deg in {within:.1%}; covered by U (k=3) {cover_u:.1%}, by 2 sd {cover_2:.1%}, "
        f"by 1 sd {cover_1:.1%}; median sd {np.median(sd):.3f} deg"
    )
    print(
        f"  identified to 0.3 deg (U <= 0.3): {ident.mean():.1%} of the logs ({int(ident.sum())}), |err| <= 0.3 in "
        f"{np.mean(a[ident] <= 0.3):.1%}, max {a[ident].max():.3f} deg; not identified: |err| <= 0.3 in "
        f"{np.mean(a[~ident] <= 0.3):.1%}, max {a[~ident].max():.3f}; median noise sd (Cramer-Rao) {np.median(sd_noise):.3f} deg"
    )
    for k in (2, 4, 6):
        m = sweeps == k
        print(
            f"  {k} sweeps: n={int(m.sum())} mean |err| {a[m].mean():.3f}, |err| <= 0.3 in {np.mean(a[m] <= 0.3):.1%}"
        )
    # the reported uncertainty covers the true error (the goal: >= 95 %) ...
    assert cover_u >= 0.95
    # ... and is neither inflated nor too small: the standard uncertainty covers about 68 %
    assert 0.55 <= cover_1 <= 0.85 and 0.88 <= cover_2 <= 0.99
    # accuracy: the goal is <= 0.3 deg on every log; measured 91.7 % (docs/homing.md says why not all:
    # on the rest the log's own Cramer-Rao bound is too wide for 0.3 deg)
    assert np.median(a) <= 0.12 and within >= 0.88
    # the goal on the logs that identify the home to 0.3 deg (the analyser's flag): every one within it
    assert ident.sum() >= 0.2 * ident.size and (a[ident] <= 0.3).all()
    assert (ident == (unc <= 0.3)).all() and (sd_noise <= sd + 1e-12).all()
