#!/usr/bin/env bash
# 20 consecutive default-option starts of the live bench, as a new user meets them (issue 27's measurement):
# 10 on an empty numba cache (bench-sim, then trocar live at once: two processes, default options), then 10 warm
# (trocar live --bench-sim on the last cache). Each runs 8 s. Prints each start's exit code, then per run: how it
# ended, start -> running, rows, the safety events and fallbacks of the first second after armed, lateness p99.
# Usage: bash benchmarks/live_starts.sh [WORKDIR]   (about 9 minutes on 2 cores; WORKDIR default a new temp dir)
set -u
here=$(cd "$(dirname "$0")/.." && pwd)
T="$here/.venv/bin/trocar"
PY="$here/.venv/bin/python"
W=${1:-$(mktemp -d)}
cd "$W" || exit 1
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
