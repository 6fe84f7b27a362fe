#!/usr/bin/env bash
# Same speed after a refactor: two builds of spreadlab, before and after, timed in alternating
# pairs pinned to the same core, on the DEM's benchmark cases — the settled 21 000-particle bed
# without and with cohesion (bench_dem, particle-steps per second, best of 3 per run) and the
# quick 45° spreading scene (`spreadlab simulate`, the spread's wall time, its bed settled once
# per build and reused). Within a pair the order alternates (before first, then after first), so
# that a core's drift in speed over minutes falls on both alike. Prints each pair's after/before
# time ratio and their median per case; the floor for a refactor is a median ≤ 1.03.
#
# Usage: BEFORE=build-before [AFTER=build] [PAIRS=5] [CORE=1] bench/bench_same_speed.sh [--quick]
#   --quick: the 2000-particle bed and the tiny scene, 2 pairs (under a minute).
# Builds nothing: each build folder needs spreadlab and bench/bench_dem.
set -euo pipefail

source "$(dirname "${BASH_SOURCE[0]}")/common.sh" "$@"
need_cmd taskset util-linux
need_cmd jq jq
before="${BEFORE:?give BEFORE=the build folder of the code before the change}"
after="${AFTER:-$build}"
before="$(cd "$before" && pwd)"
after="$(cd "$after" && pwd)"
for b in "$before" "$after"; do
  need_exe "$b/spreadlab" "cmake --build $b --target spreadlab bench_dem"
  need_exe "$b/bench/bench_dem" "cmake --build $b --target spreadlab bench_dem"
done
pairs="${PAIRS:-5}"
core="${CORE:-1}"
size=21000
scene="$root/examples/spread_blade45_ti64_quick.toml"
if [[ $quick == 1 ]]; then
  pairs=2
  size=2000
  scene="$root/examples/spread_blade45_ti64_tiny.toml"
fi

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
export TMPDIR="$work"  # bench_dem keeps its settled bed here (--keep-beds), shared by both builds

# bed_time BUILD VARIANT: seconds per million particle-steps of one bench_dem run (1 thread).
bed_time() {
  taskset -c "$core" "$1/bench/bench_dem" --sizes "$size" --threads 1 --keep-beds >"$work/dem.txt"
  awk -v v="$2" 'index($0, v) { for (i = 1; i <= NF; ++i) if ($i == "1") { print 1e6 / $(i + 1); exit } }' \
    "$work/dem.txt"
}
# spread_time BUILD: the quick scene's spreading wall time (s), its bed from the build's cache.
spread_time() {
  local dir="$work/$(basename "$(dirname "$1")")_$(basename "$1")"
  mkdir -p "$dir"
  (cd "$dir" && taskset -c "$core" "$1/spreadlab" simulate "$scene" --threads 1 --quiet \
    --db s.sqlite --json - | jq -r .wall_s)
}
# Settle each build's bed once (not timed).
for b in "$before" "$after"; do spread_time "$b" >/dev/null; done
bed_time "$before" "default" >/dev/null  # the shared bed

declare -A t
for ((k = 1; k <= pairs; ++k)); do
  order=("$before" "$after")
  ((k % 2 == 0)) && order=("$after" "$before")
  for b in "${order[@]}"; do
    side=$([[ $b == "$before" ]] && echo before || echo after)
    t[$k,$side,bed]=$(bed_time "$b" "friction+rolling (default)")
    t[$k,$side,bed_cohesion]=$(bed_time "$b" "+ adhesion")
    t[$k,$side,spread]=$(spread_time "$b")
  done
done

median() { sort -g | awk '{ a[NR] = $1 } END { print (NR % 2) ? a[(NR + 1) / 2] : (a[NR / 2] + a[NR / 2 + 1]) / 2 }'; }
echo "bench_same_speed  commit $(git -C "$root" rev-parse --short HEAD)  cores $(nproc)  pinned to core $core, 1 thread"
echo "  before: $before ($("$before/spreadlab" --version))"
echo "  after:  $after ($("$after/spreadlab" --version))"
printf "%-38s %12s %12s %8s  %s\n" case "before" "after" median "after/before per pair"
worst=0
for c in bed bed_cohesion spread; do
  case $c in
    bed) label="bed $size, no cohesion (s/1e6 p-steps)" ;;
    bed_cohesion) label="bed $size, gamma 0.32 (s/1e6 p-steps)" ;;
    spread) label="$(basename "$scene" .toml) (s)" ;;
  esac
  ratios=""
  for ((k = 1; k <= pairs; ++k)); do
    ratios+="$(awk -v a="${t[$k,after,$c]}" -v b="${t[$k,before,$c]}" 'BEGIN { printf "%.3f ", a / b }')"
  done
  mb=$(for ((k = 1; k <= pairs; ++k)); do echo "${t[$k,before,$c]}"; done | median)
  ma=$(for ((k = 1; k <= pairs; ++k)); do echo "${t[$k,after,$c]}"; done | median)
  mr=$(echo $ratios | tr ' ' '\n' | median)
  printf "%-38s %12.4g %12.4g %8.3f  %s\n" "$label" "$mb" "$ma" "$mr" "$ratios"
  worst=$(awk -v w="$worst" -v r="$mr" 'BEGIN { print (r > w) ? r : w }')
done
echo "worst median ratio $worst (floor: ≤ 1.03)"
