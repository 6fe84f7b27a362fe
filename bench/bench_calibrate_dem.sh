#!/usr/bin/env bash
# The whole calibration loop on the quick 45° Ti-6Al-4V scene (examples/calib_blade45_quick.toml):
# "measured" layers made by the DEM at γ = 0.11 mJ/m² with seeds the calibration never uses,
# through synthetic frames and the inversion; then calibrations over budgets (7, 11, 15, 20 DEM
# runs) and seeds per point (1, 2 where the budget allows). The runs share one database, so an
# evaluation (γ, seed) is computed once and reused by the calibrations that ask for it; the
# "dem_s" column is the sum of the run times of each calibration's own evaluations — what it
# costs alone on this machine.
#
# Usage: bench/bench_calibrate_dem.sh [--quick]   (--quick: the tiny scene, budgets 6 and 8)
# Builds nothing: it expects build/spreadlab; BUILD_DIR overrides the build folder.
set -euo pipefail

source "$(dirname "${BASH_SOURCE[0]}")/common.sh" "$@"
exe="$build/spreadlab"
need_exe "$exe" "cmake --build build"

if ((quick)); then
  config="$root/examples/calib_blade45_tiny.toml"
  cases="6:1 8:1"
else
  config="$root/examples/calib_blade45_quick.toml"
  cases="7:1 11:1 15:1 15:2 20:1 20:2"
fi
work="${WORK_DIR:-$(mktemp -d)}"
mkdir -p "$work"
echo "bench_calibrate_dem  commit $(git -C "$root" describe --always --dirty 2>/dev/null || echo unknown)  cores $(nproc)"
echo "config $config, truth γ = 0.11 mJ/m²"
printf "%6s %5s %5s %10s %8s %22s %8s %6s %6s %8s\n" budget seeds runs gamma_hat rel_err \
  "95% interval (mJ/m2)" w95_ln in99 in95 dem_s
for c in $cases; do
  budget="${c%%:*}"
  s="${c##*:}"
  seeds="[1]"
  ((s == 2)) && seeds="[1,2]"
  out="$work/b${budget}s${s}.json"
  (cd "$work" && "$exe" calibrate "$config" --set "calibration.budget=$budget" \
    --set "calibration.seeds=$seeds" --threads 2 --db bench.sqlite --quiet --json "$out")
  python3 - "$out" "$work/bench.sqlite" "$budget" "$s" <<'PY'
import json, math, sqlite3, sys
j = json.load(open(sys.argv[1]))
db = sqlite3.connect(sys.argv[2])
ids = [e["run_id"] for e in j["evaluations"]]
dem_s = sum(db.execute("SELECT wall_s FROM dem_runs WHERE run_id = ?", (i,)).fetchone()[0] for i in ids)
truth = 0.11
g = j["gamma_hat_mj_m2"]
iv = {round(i["level"], 2): i for i in j["intervals"]}
i95, i99 = iv[0.95], iv[0.99]
def inside(i): return i["lo_mj_m2"] <= truth <= i["hi_mj_m2"]
text = "%.4g-%.4g%s" % (i95["lo_mj_m2"], i95["hi_mj_m2"], "" if i95["kind"] == "interval" else " (" + i95["kind"] + ")")
print("%6s %5s %5d %10.4f %+8.3f %22s %8.3f %6s %6s %8.0f" % (sys.argv[3], sys.argv[4], len(ids), g,
      g / truth - 1, text, math.log(i95["hi_mj_m2"] / i95["lo_mj_m2"]), inside(i99), inside(i95), dem_s))
PY
done
echo "(work folder: $work)"
