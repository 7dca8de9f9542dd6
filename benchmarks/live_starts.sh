#!/usr/bin/env bash
# The live bench's starts and its update latency, as a new user meets them (default options throughout).
#
# Usage: bash benchmarks/live_starts.sh [MODE] [WORKDIR]   (WORKDIR default a new temp dir)
#
#   starts   (default) 20 consecutive starts (issue 27's measurement): 10 on an empty numba cache (bench-sim, then
#            trocar live at once: two processes), then 10 warm (trocar live --bench-sim on the last cache). Each
#            runs 8 s. Prints each start's exit code, then per run: how it ended, start -> running, the safety
#            events and fallbacks of the first second after armed, lateness p99. About 9 minutes on 2 cores.
#   cold     one cold start and one warm start (issue 31, item 4): bench-sim on an empty numba cache
#            (NUMBA_CACHE_DIR a new folder) until it serves, then trocar live against it until armed; then both
#            again on the cache they left. Prints start -> serving and start -> armed (s), wall clock.
#   latency  issue 31, item 2: N runs (default 5, LIVE_RUNS=N) of 10 s of trocar live beside bench-sim (two
#            processes, default options: SCHED_FIFO, mlockall, gc.freeze; recording and the command-authority
#            claim on), on a warm cache. Prints per run receipt -> servo_cp (median, p99), tick lateness (p99,
#            fraction > 2 ms, the host's steal), then the stage-by-stage breakdown over all runs (the per-tick
#            table's STAGE_COLUMNS: docs/live.md, "Where an update's time goes"). The minimal client beside it:
#            TROCAR_BENCH_SIM_S=10 TROCAR_BENCH_SIM_SUBJECTS=5 .venv/bin/python -m pytest benchmarks/bench_bench_sim.py -q -s
set -u
here=$(cd "$(dirname "$0")/.." && pwd)
T="$here/.venv/bin/trocar"
PY="$here/.venv/bin/python"
MODE=starts
case "${1:-}" in starts|cold|latency) MODE=$1; shift ;; esac
W=${1:-$(mktemp -d)}
cd "$W" || exit 1

serve() {  # serve PORT TAG: bench-sim in the background (its pid in BS), returns once it serves; prints the time
  local t0; t0=$(date +%s.%N)
  "$T" bench-sim --serve "127.0.0.1:$1" --duration 300 > "bs_$2.out" 2> "bs_$2.err" &
  BS=$!
  until grep -q "serving on" "bs_$2.out" 2>/dev/null; do
    kill -0 $BS 2>/dev/null || { echo "bench-sim $2 exited before serving"; return 1; }
    sleep 0.02
  done
  echo "$2: bench-sim start -> serving $(echo "$(date +%s.%N) - $t0" | bc) s"
}

if [ "$MODE" = cold ]; then
  export NUMBA_CACHE_DIR="$W/cache"; rm -rf "$NUMBA_CACHE_DIR"
  for pass in cold warm; do
    P=$(( 19200 + RANDOM % 500 ))
    serve $P $pass || exit 1
    t0=$(date +%s.%N)
    "$T" live --tracker "igtl://127.0.0.1:$P" --duration 2 --out "live_$pass" > "live_$pass.out" 2> "live_$pass.err" &
    LV=$!
    until grep -q "live: armed" "live_$pass.err" 2>/dev/null; do
      kill -0 $LV 2>/dev/null || { echo "live $pass exited before armed"; break; }
      sleep 0.02
    done
    echo "$pass: live start -> armed $(echo "$(date +%s.%N) - $t0" | bc) s"
    wait $LV; echo "$pass: live exit $?"
    kill $BS 2>/dev/null; wait $BS 2>/dev/null
  done
  exit 0
fi

if [ "$MODE" = latency ]; then
  for i in $(seq 1 "${LIVE_RUNS:-5}"); do
    P=$(( 19200 + i ))
    serve $P "lat_$i" > /dev/null || exit 1
    "$T" live --tracker "igtl://127.0.0.1:$P" --duration 10 --out "lat_$i" > "live_lat_$i.out" 2> "live_lat_$i.err"
    echo "latency run $i exit $? (load $(cut -d' ' -f1-3 /proc/loadavg))"
    kill $BS 2>/dev/null; wait $BS 2>/dev/null
  done
  "$PY" - "$W" <<'PY'
import glob, json, sys
import numpy as np
import pyarrow.parquet as pq
from trocar.bench import STAGE_COLUMNS
order = ("t_rx_s",) + STAGE_COLUMNS
by_stage: dict[str, list] = {}
for d in sorted(glob.glob(sys.argv[1] + "/lat_*/")):
    t = pq.read_table(d + "ticks.parquet").to_pydict()
    tm = json.load(open(d + "manifest.json")).get("timing") or {}
    c = {k: np.asarray(t[k], float) for k in order}
    sent = np.isfinite(c["t_sent_s"]) & np.isfinite(c["t_rx_s"])
    lat = 1e3 * (c["t_sent_s"] - c["t_rx_s"])[sent]
    print(f"{d.rstrip('/').rsplit('/', 1)[-1]}: {sent.sum()} updates sent, receipt -> servo_cp median {np.median(lat):.3f} "
          f"p99 {np.percentile(lat, 99):.3f} ms; tick lateness p99 {tm.get('lateness_p99_ms', float('nan')):.3f} ms, "
          f"> 2 ms {100 * tm.get('late_2ms_fraction', float('nan')):.2f} %, steal {tm.get('steal_ms')} ms")
    by_stage.setdefault("t_rx_s -> t_sent_s (receipt -> servo_cp)", []).append(lat)
    for a, b in zip(order[1:-1], order[2:]):
        by_stage.setdefault(f"{a} -> {b}", []).append(1e3 * (c[b] - c[a])[sent])
    by_stage.setdefault("t_readable_s -> t_sent_s (whole update)", []).append(1e3 * (c["t_sent_s"] - c["t_readable_s"])[sent])
print(f"{'stage (ms, all runs)':44s} {'median':>7s} {'p90':>7s} {'p99':>7s}")
for k, v in by_stage.items():
    v = np.concatenate(v)
    print(f"{k:44s} {np.median(v):7.3f} {np.percentile(v, 90):7.3f} {np.percentile(v, 99):7.3f}")
PY
  exit 0
fi

for i in $(seq 1 10); do
  export NUMBA_CACHE_DIR="$W/cache_$i"; rm -rf "$NUMBA_CACHE_DIR"
  P=$(( 19100 + i ))
  "$T" bench-sim --serve 127.0.0.1:$P --duration 120 > "bs_$i.out" 2> "bs_$i.err" &
  BS=$!
  "$T" live --tracker igtl://127.0.0.1:$P --duration 8 --out "cold_$i" > "live_cold_$i.out" 2> "live_cold_$i.err"
  echo "cold $i exit $?"
  kill $BS 2>/dev/null; wait $BS 2>/dev/null
done
export NUMBA_CACHE_DIR="$W/cache_10"
for i in $(seq 1 10); do
  "$T" live --bench-sim --duration 8 --out "warm_$i" > "live_warm_$i.out" 2> "live_warm_$i.err"
  echo "warm $i exit $?"
done
"$PY" - "$W" <<'PY'
import glob, json, sys
import numpy as np
import pyarrow.parquet as pq
for d in sorted(glob.glob(sys.argv[1] + "/cold_*")) + sorted(glob.glob(sys.argv[1] + "/warm_*")):
    m = json.load(open(d + "/manifest.json"))
    st = {s["stage"]: s["t_s"] for s in m.get("stages", [])}
    try:
        t = pq.read_table(d + "/ticks.parquet").to_pydict()
        first = np.asarray(t["t_s"]) < 1.0
        ev = sorted((set(np.asarray(t["safety_event"])[first]) | set(np.asarray(t["fallback"])[first])) - {""})
    except OSError as exc:
        ev = [str(exc)]
    tm = m.get("timing") or {}
    print(d.rsplit("/", 1)[-1], m["status"], m.get("reason"), "start->running %.1f s" % st.get("running", -1.0),
          "first-second events", ev, "lateness p99", tm.get("lateness_p99_ms"))
PY
