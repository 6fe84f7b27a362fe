#!/usr/bin/env bash
# The spreading scene side by side: spreadlab against LIGGGHTS 3.8 on this machine, from the same
# settled pile, the 45° blade (a moving mesh of the same profile in LIGGGHTS), at 50 mm/s, on 2
# cores (spreadlab: 2 OpenMP threads, with and without freezing; LIGGGHTS: 2 MPI ranks), γ = 0
# (LIGGGHTS 3.8 has no DMT cohesion; bench/liggghts/spread.in gives the law). Both layers go
# through one projection and one statistics code (bench_dem_liggghts spread-layer for
# LIGGGHTS's final dump). spreadlab is timed around dem::RunSpread, LIGGGHTS from its log (the
# "Loop time of" of its three segments): both exclude reading and setup.
#
# Usage: bench/bench_liggghts_spread.sh [--quick]
#   full: examples/spread_blade45_ti64.toml (21 000 particles, 7 mm; about 20 minutes)
#   --quick: the tiny variant (1 400 particles; under a minute)
# REPEAT=N runs spreadlab with freezing and LIGGGHTS N times each, alternating, and keeps the
# fastest of each (default 1): the machine's speed drifts over the script's minutes, and one
# run of each carries that drift into their ratio. The run without freezing is made once.
# Builds nothing: it expects build/bench/bench_dem_liggghts; BUILD_DIR overrides the build folder.
set -euo pipefail

source "$(dirname "${BASH_SOURCE[0]}")/common.sh" "$@"
repeat="${REPEAT:-1}"
[[ "$repeat" =~ ^[1-9][0-9]*$ ]] || { echo "bench_liggghts_spread: REPEAT must be a positive integer" >&2; exit 2; }
tool="$build/bench/bench_dem_liggghts"
input="$here/liggghts/spread.in"
need_cmd liggghts liggghts
need_cmd mpirun openmpi-bin
need_exe "$tool" "cmake --build build --target bench_dem_liggghts"
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1

if ((quick)); then
  scene="$root/examples/spread_blade45_ti64_tiny.toml"
else
  scene="$root/examples/spread_blade45_ti64.toml"
fi
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

echo "bench_liggghts_spread  commit $(git -C "$root" describe --always --dirty 2>/dev/null || echo unknown)  cores $(nproc)"
echo "scene $scene, γ = 0, 2 cores each"
"$tool" spread-export --scene "$scene" --out "$work"
# shellcheck disable=SC1091
source "$work/params.txt"

field() { sed -n "s/.*\b$1=\([^ ]*\).*/\1/p" <<<"$2"; }
off=$("$tool" spread-run --scene "$scene" --bed "$work" --threads 2 --no-freeze)
n_settle=$(field settle_steps "$off")
on="" on_wall="" lig_wall="" on_walls="" lig_walls=""
for ((k = 1; k <= repeat; ++k)); do
  run=$("$tool" spread-run --scene "$scene" --bed "$work" --threads 2)
  w=$(field wall_s "$run")
  on_walls="$on_walls $w"
  if [[ -z "$on_wall" ]] || awk -v a="$w" -v b="$on_wall" 'BEGIN {exit !(a < b)}'; then
    on=$run on_wall=$w
  fi
  mpirun -n 2 liggghts -in "$input" -log "$work/lig.log" \
    -var datafile "$work/bed.data" -var stlfile "$work/blade.stl" -var dumpfile "$work/final.dump" \
    -var thermoevery 20000 -var dt "$dt" -var kn "$kn" -var kt "$kt" -var gamman "$gamman" \
    -var gammat "$gammat" -var mu "$mu" -var mur "$mur" -var skin "$skin" -var g "$g" \
    -var speed "$speed" -var n_back "$n_back" -var n_travel "$n_travel" -var n_settle "$n_settle" \
    >"$work/lig.screen" 2>&1 || { tail -20 "$work/lig.screen" >&2; exit 1; }
  w=$(awk '/^Loop time of/ {s += $4} END {printf "%.4g", s}' "$work/lig.log")
  lig_walls="$lig_walls $w"
  if [[ -z "$lig_wall" ]] || awk -v a="$w" -v b="$lig_wall" 'BEGIN {exit !(a < b)}'; then
    lig_wall=$w
  fi
done
lig=$("$tool" spread-layer --scene "$scene" --dump "$work/final.dump")

printf '\n  %-28s %9s %9s %10s %10s %12s\n' code wall_s "vs lig." deposited mean_um variance_um2
row() {
  local name=$1 line=$2 wall=$3
  printf '  %-28s %9.1f %9.3f %10s %10.3f %12.3f\n' "$name" "$wall" \
    "$(awk -v a="$wall" -v b="$lig_wall" 'BEGIN {print a / b}')" "$(field deposited "$line")" \
    "$(field mean_um "$line")" "$(field variance_um2 "$line")"
}
row "spreadlab (no freezing)" "$off" "$(field wall_s "$off")"
row "spreadlab (freezing)" "$on" "$on_wall"
row "LIGGGHTS 3.8 (2 ranks)" "$lig" "$lig_wall"
echo
echo "  runs, alternating (the fastest of each is shown): spreadlab (freezing)$on_walls s; LIGGGHTS$lig_walls s"
echo "  steps: blade $((n_back + n_travel)) (LIGGGHTS stops at the sink, spreadlab 2 r_max past it), settle $n_settle"
echo "  law differences (bench/liggghts/spread.in, bed.in): LIGGGHTS's dashpot matches ours for the"
echo "  median pair only; its rolling spring has no dashpot; the blade is a mesh (edges and faces"
echo "  each a contact), ours one contact from the solid's signed distance."
