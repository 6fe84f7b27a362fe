#!/usr/bin/env bash
# A 7-case surface-energy sweep of the quick 45° scene, run in turn (one process, 2 threads) and
# under `mpirun -n 2` (2 ranks of 1 thread), each into its own database: wall time of each, and
# whether every case's layer file (its SHA-256 in the database) is the same both ways.
#
# Usage: bench/bench_sweep.sh [--quick]     (--quick: the tiny scene, under a minute or two)
# Builds nothing: it expects build/spreadlab; BUILD_DIR overrides the build folder.
set -euo pipefail

source "$(dirname "${BASH_SOURCE[0]}")/common.sh" "$@"
exe="$build/spreadlab"
need_exe "$exe" "cmake --build build"
need_cmd mpirun openmpi-bin
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1

if ((quick)); then
  scene="$root/examples/spread_blade45_ti64_tiny.toml"
else
  scene="$root/examples/spread_blade45_ti64_quick.toml"
fi
gammas="dem.surface_energy=0.02,0.04,0.08,0.16,0.32,0.64,1.28"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
mkdir -p "$work/seq" "$work/mpi"

echo "bench_sweep  commit $(git -C "$root" describe --always --dirty 2>/dev/null || echo unknown)  cores $(nproc)"
echo "scene $scene, 7 surface energies"
t0=$(date +%s.%N)
(cd "$work/seq" && "$exe" sweep "$scene" --set "$gammas" --threads 2 --db seq.sqlite --quiet)
t1=$(date +%s.%N)
(cd "$work/mpi" && mpirun -n 2 "$exe" sweep "$scene" --set "$gammas" --threads 1 --db mpi.sqlite --quiet)
t2=$(date +%s.%N)

q="SELECT d.surface_energy_mj_m2, l.sha256, s.mean_um, s.variance_um2 FROM dem_runs d
   JOIN layers l ON l.id = d.layer_id JOIN layer_stats s ON s.layer_id = l.id
   ORDER BY d.surface_energy_mj_m2"
sqlite3 "$work/seq/seq.sqlite" "$q" >"$work/seq.txt"
sqlite3 "$work/mpi/mpi.sqlite" "$q" >"$work/mpi.txt"
done_seq=$(sqlite3 "$work/seq/seq.sqlite" "SELECT count(*) FROM runs WHERE command = 'simulate' AND status = 'done'")
done_mpi=$(sqlite3 "$work/mpi/mpi.sqlite" "SELECT count(*) FROM runs WHERE command = 'simulate' AND status = 'done'")

printf '\n  %-22s %9s %12s\n' run wall_s cases_done
printf '  %-22s %9.1f %12s\n' "in turn (2 threads)" "$(echo "$t1 - $t0" | bc)" "$done_seq"
printf '  %-22s %9.1f %12s\n' "mpirun -n 2 (1 each)" "$(echo "$t2 - $t1" | bc)" "$done_mpi"
echo
printf '  %8s %10s %12s  %s\n' "γ mJ/m²" mean_um variance_um2 "layer file"
while IFS='|' read -r g sha m v; do
  printf '  %8s %10.3f %12.3f  %s\n' "$g" "$m" "$v" "${sha:0:16}"
done <"$work/seq.txt"
if cmp -s "$work/seq.txt" "$work/mpi.txt"; then
  echo; echo "  every case identical in turn and under mpirun (layer SHA-256 and statistics)"
else
  echo; echo "  DIFFERENT results:"; diff "$work/seq.txt" "$work/mpi.txt" || true
fi
