#!/usr/bin/env bash
# Runs every libFuzzer target (tests/fuzz) for a while over its kept corpus and tables, per
# target: seconds, executions, executions per second, the working corpus it grew, and findings
# (crashes, leaks, sanitizer reports, hangs, huge allocations; each is written to
# $WORK/<target>/findings/ — keep it in tests/corpus/<target>/ once fixed).
#
# Usage: bench/bench_fuzz.sh [--quick]      (--quick: 4 s per target; default 120 s per target)
# Builds nothing: it expects the fuzz build, made by
#   cmake -S . -B build-san -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
#     -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O2 -g" -DCMAKE_C_COMPILER=clang \
#     -DCMAKE_CXX_COMPILER=clang++ -DSPREADLAB_SANITIZE=address,undefined -DSPREADLAB_FUZZ=ON
#   cmake --build build-san -j2
# BUILD_DIR overrides build-san; FUZZ_SECONDS overrides the time per target; WORK keeps the
# working corpora and findings (default: a temporary folder, removed at the end).
set -euo pipefail

BUILD_DIR="${BUILD_DIR:-$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)/build-san}"
source "$(dirname "${BASH_SOURCE[0]}")/common.sh" "$@"
seconds="${FUZZ_SECONDS:-$( ((quick)) && echo 4 || echo 120)}"
targets=(fuzz_scene_toml fuzz_beam_toml fuzz_calibrate_toml fuzz_foils_toml fuzz_pipeline_toml
         fuzz_depth_map_h5 fuzz_frames_h5 fuzz_restart_h5 fuzz_transmission_h5 fuzz_tiff fuzz_db_sql)
for t in "${targets[@]}"; do
  need_exe "$build/tests/fuzz/$t" "configure build-san with -DSPREADLAB_FUZZ=ON (see this script's header)"
done
if [[ -n "${WORK:-}" ]]; then work="$WORK"; mkdir -p "$work"; else
  work="$(mktemp -d)"; trap 'rm -rf "$work"' EXIT
fi

echo "bench_fuzz  commit $(git -C "$root" describe --always --dirty 2>/dev/null || echo unknown)  cores $(nproc)  ${seconds} s per target"
printf '%-22s %8s %12s %10s %8s %9s\n' target seconds executions exec/s corpus findings
total_exec=0 total_find=0
for t in "${targets[@]}"; do
  w="$work/$t"
  mkdir -p "$w/corpus" "$w/findings"
  t0=$(date +%s.%N)
  set +e
  ASAN_OPTIONS=detect_leaks=1 "$build/tests/fuzz/$t" -max_total_time="$seconds" -timeout=10 \
    -rss_limit_mb=3072 -malloc_limit_mb=1024 -print_final_stats=1 \
    -artifact_prefix="$w/findings/" "$w/corpus" "$root/tests/corpus/$t" >"$w/log.txt" 2>&1
  set -e
  t1=$(date +%s.%N)
  # The final statistics, or (a finding stops the target) its last status line.
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$w/log.txt" | tail -1)
  [[ -n "$execs" ]] || execs=$(grep -o '^#[0-9]*' "$w/log.txt" | tr -d '#' | tail -1)
  execs=${execs:-0}
  findings=$(find "$w/findings" -type f | wc -l)
  corpus=$(find "$w/corpus" -type f | wc -l)
  awk -v t="$t" -v a="$t0" -v b="$t1" -v e="$execs" -v c="$corpus" -v f="$findings" \
    'BEGIN { printf "%-22s %8.0f %12d %10.0f %8d %9d\n", t, b - a, e, e / (b - a), c, f }'
  total_exec=$((total_exec + execs))
  total_find=$((total_find + findings))
done
printf 'SUMMARY\tfuzz\t%d executions over %d targets\t%d findings\n' "$total_exec" "${#targets[@]}" "$total_find"
