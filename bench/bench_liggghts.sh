#!/usr/bin/env bash
# DEM speed side by side: spreadlab's engine against LIGGGHTS 3.8 on this machine, on the same
# bed (same positions, radii, velocities, time step, stiffnesses, friction, skin), in one run.
#
# Part 1, speed: a settled bed of N particles (21000; --quick: 2000) exported once by
# bench_dem_liggghts, then the same number of steps on 1 and 2 cores (spreadlab: OpenMP
# threads; LIGGGHTS: MPI ranks), without and with cohesion. spreadlab is timed around
# Engine::Run, LIGGGHTS from its log ("Loop time of ..."): both exclude reading and setup.
# Part 2, packing from the same initial state: the inserted, unsettled bed, settled by both codes
# for the same number of steps (full: the steps spreadlab's own settle needed for this N).
# Every packing fraction is measured by one function (dem::MeasureBed) on each code's final
# positions, and the coordination number likewise from positions.
#
# The two laws differ in details (see bench/liggghts/bed.in and the notes printed at the end):
# this compares speed, and the packing columns show how far the two dynamics agree.
#
# Usage: bench/bench_liggghts.sh [--quick]     (--quick: 2000 particles, few steps, < 1 min)
# REPEAT=N runs each speed row N times, the two codes alternating, and keeps the fastest run of
# each (default 1; on a machine shared with others, 3). CORES="1" runs the speed rows on 1 core
# only (default "1 2"). A 1-core run of either code is pinned (taskset) to the same core as the
# other code's run of that round, round k to core (k-1) mod nproc: the cores of a shared machine
# can differ in speed by tens of per cent for minutes, and an unpinned run lands on either.
# Builds nothing: it expects build/bench/bench_dem_liggghts (cmake --build build --target
# bench_dem_liggghts); BUILD_DIR overrides the build directory.
set -euo pipefail

source "$(dirname "${BASH_SOURCE[0]}")/common.sh" "$@"
tool="$build/bench/bench_dem_liggghts"
input="$here/liggghts/bed.in"
need_cmd liggghts liggghts
need_cmd mpirun openmpi-bin
need_cmd taskset util-linux
need_exe "$tool" "cmake --build build --target bench_dem_liggghts"
[[ -f "$input" ]] || { echo "bench_liggghts: missing $input" >&2; exit 2; }

# Open MPI refuses to start as root without these (CI runs as root).
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT

gamma_j_m2=0.32e-3  # spreadlab's DMT surface energy for the cohesive runs
repeat="${REPEAT:-1}"
[[ "$repeat" =~ ^[1-9][0-9]*$ ]] || { echo "bench_liggghts: REPEAT must be a positive integer" >&2; exit 2; }
if ((quick)); then
  particles=2000
  steps=${STEPS:-500}  # STEPS overrides (for a longer quick comparison)
  settle_compare_steps=8000  # about 10 ms: the lowest layers land
else
  particles=21000
  steps=  # calibrated below: >= 20 s for every LIGGGHTS run
  settle_compare_steps=  # the steps spreadlab's settle took, from the settled export
fi

# Value of key=... on a bench_dem_liggghts output line.
kv() { sed -n "s/.*[ ]$1=\([^ ]*\).*/\1/p" <<<"$2"; }
# param DIR NAME: a value from DIR/params.txt (written by bench_dem_liggghts export).
param() { sed -n "s/^$2=\([^ #]*\).*/\1/p" "$1/params.txt"; }

fail() {
  echo "bench_liggghts: $1" >&2
  if [[ -n "${2:-}" && -f "$2" ]]; then
    echo "--- last lines of $(basename "$2"):" >&2
    tail -n 20 "$2" >&2
  fi
  exit 1
}

# pin CORES CORE: the command prefix that pins a 1-core run to CORE (nothing for more cores).
pin() { if (($1 == 1)); then echo "taskset -c $2"; fi; }

# run_liggghts TAG BED_DIR STEPS RANKS COHESION [ROLLING [CORE]]: runs bed.in, sets the globals
# lg_pss (particle-steps/s from the loop time), lg_loop_s, lg_line (the packing tool's line),
# lg_note (whitelist / lost-atom remarks). One rank runs on CORE (default 0).
run_liggghts() {
  local tag=$1 bed=$2 nsteps=$3 ranks=$4 cohesion=$5 rolling=${6:-epsd2} core=${7:-0}
  local log="$work/$tag.log" dump="$work/$tag.dump"
  local vars=() name
  for name in dt kn kt gamman gammat mu mur skin g ced; do
    vars+=(-var "$name" "$(param "$bed" "$name")")
  done
  # In the work directory: LIGGGHTS may drop files (log.liggghts) where it runs.
  # One rank: pinned by taskset, which Open MPI's own binding would override.
  local bind=()
  ((ranks == 1)) && bind=(--bind-to none)
  # shellcheck disable=SC2046
  (cd "$work" && $(pin "$ranks" "$core") mpirun -np "$ranks" "${bind[@]}" --oversubscribe \
    liggghts -in "$input" -log "$log" \
    -screen none -nocite "${vars[@]}" -var datafile "$bed/bed.data" -var dumpfile "$dump" \
    -var steps "$nsteps" -var thermoevery "$((nsteps > 10 ? nsteps / 2 : nsteps))" \
    -var cohesion "$cohesion" -var rolling "$rolling" >"$work/$tag.out" 2>&1) ||
    fail "LIGGGHTS run '$tag' failed" "$log"
  # "Loop time of T on P procs for S steps with N atoms": T and N (N after any losses).
  local loop re='^Loop time of \([^ ]*\) on [0-9]* procs for [0-9]* steps with \([0-9]*\) atoms.*'
  loop="$(sed -n "s/$re/\1 \2/p" "$log" | tail -n 1)"
  [[ -n "$loop" ]] || fail "no 'Loop time of' line in the log of '$tag'" "$log"
  local atoms
  read -r lg_loop_s atoms <<<"$loop"
  lg_pss="$(awk -v a="$atoms" -v s="$nsteps" -v t="$lg_loop_s" 'BEGIN { printf "%.4g", a * s / t }')"
  lg_line="$("$tool" packing --dump "$dump" --bed "$bed")" || fail "packing of '$tag' failed"
  lg_note=""
  if grep -q "contact model you specified is not located in any whitelist" "$log"; then
    lg_note="generic kernel (not whitelisted)"
  fi
  local lost
  lost="$(kv lost "$lg_line")"
  if [[ "$lost" != "0" ]] || grep -q "Lost atoms" "$log"; then
    lg_note="${lg_note:+$lg_note; }LOST $lost particles"
  fi
  return 0
}

# run_spreadlab BED_DIR STEPS THREADS GAMMA [CORE]: sets sl_line (the tool's output line). One
# thread runs on CORE (default 0).
run_spreadlab() {
  # shellcheck disable=SC2046
  sl_line="$(OMP_NUM_THREADS="$3" $(pin "$3" "${5:-0}") "$tool" run --bed "$1" --steps "$2" \
    --threads "$3" --gamma "$4")" || fail "spreadlab run failed (bed $1, $3 threads, gamma $4)"
}

commit="$(git -C "$root" rev-parse --short HEAD 2>/dev/null || echo unknown)"
if [[ -n "$(git -C "$root" status --porcelain 2>/dev/null)" ]]; then
  commit="$commit (+ uncommitted changes)"
fi
# In the work directory, since even `liggghts -h` writes a log.liggghts; it also exits non-zero.
liggghts_version="$( (cd "$work" && liggghts -h 2>/dev/null) |
  sed -n 's/^LIGGGHTS (Version \([^,]*\),.*/\1/p' | head -n 1 || true)"

# nproc without the OpenMP variables, which it would otherwise honour.
cores_total="$(env -u OMP_NUM_THREADS -u OMP_THREAD_LIMIT nproc)"
echo "bench_liggghts  commit $commit  cores (nproc) $cores_total  ${liggghts_version:-LIGGGHTS ?}" \
  " load average $(cut -d ' ' -f 1 /proc/loadavg 2>/dev/null || echo '?') (timings need a quiet machine)"
echo

# ---- Part 1: speed on a settled bed ---------------------------------------------------------
settled="$work/settled"
export_line="$("$tool" export --particles "$particles" --out "$settled" --settled)" ||
  fail "export of the settled bed failed"
dt="$(param "$settled" dt)"
ced="$(param "$settled" ced)"
settle_steps="$(kv settle_steps "$export_line")"
echo "settled bed: $particles particles, spreadlab settle $settle_steps steps" \
  "($(kv settle_simulated_s "$export_line") s simulated, converged $(kv converged "$export_line"))," \
  "packing $(kv packing_fraction "$export_line"), dt $dt s"

if [[ -z "$steps" ]]; then
  # Calibration: a short 2-rank LIGGGHTS run gives its speed; the 2-rank runs are the fastest,
  # so steps for 25 s of those make every LIGGGHTS run last at least 20 s.
  run_liggghts calibrate "$settled" 200 2 0
  steps="$(awk -v p="$lg_pss" -v n="$particles" 'BEGIN {
    s = 25 * p / n; s = 100 * int((s + 99) / 100); if (s < 1000) s = 1000; print s }')"
fi
[[ -n "$settle_compare_steps" ]] || settle_compare_steps="$settle_steps"

echo "speed: $steps steps per run, best of $repeat (1-core runs of both codes pinned to one core," \
  "round k to core (k-1) mod $cores_total); cohesion: spreadlab DMT gamma = $gamma_j_m2 J/m^2 (with its" \
  "van der Waals tail), LIGGGHTS SJKR cohesionEnergyDensity = $(printf '%.4g' "$ced") J/m^3"
echo
row() { printf '%-10s %-9s %5s %17s %18s %8s %9s %8s  %s\n' "$@"; }
row "code" "cohesion" "cores" "particle-steps/s" "per-core ratio s/L" "wall s" \
  "packing" "Z" "note"
for cohesion in 0 1; do
  for cores in ${CORES:-1 2}; do
    if ((cohesion)); then label="yes"; gamma=$gamma_j_m2; else label="no"; gamma=0; fi
    # REPEAT runs of each code, alternating; the fastest of each is kept (a noisy machine only
    # ever slows a run down).
    best_sl="" best_lg="" best_lg_loop="" best_lg_line="" best_lg_note=""
    for ((rep = 1; rep <= repeat; rep++)); do
      core=$(((rep - 1) % cores_total))
      run_spreadlab "$settled" "$steps" "$cores" "$gamma" "$core"
      if [[ -z "$best_sl" ]] || awk -v a="$(kv particle_steps_per_s "$sl_line")" \
        -v b="$(kv particle_steps_per_s "$best_sl")" 'BEGIN { exit !(a > b) }'; then
        best_sl="$sl_line"
      fi
      run_liggghts "speed_c${cohesion}_n${cores}" "$settled" "$steps" "$cores" "$cohesion" \
        epsd2 "$core"
      if [[ -z "$best_lg" ]] || awk -v a="$lg_pss" -v b="$best_lg" 'BEGIN { exit !(a > b) }'; then
        best_lg="$lg_pss" best_lg_loop="$lg_loop_s" best_lg_line="$lg_line" best_lg_note="$lg_note"
      fi
    done
    sl_line="$best_sl" lg_pss="$best_lg" lg_loop_s="$best_lg_loop" lg_line="$best_lg_line"
    lg_note="$best_lg_note"
    sl_pss="$(kv particle_steps_per_s "$sl_line")"
    ratio="$(awk -v a="$sl_pss" -v b="$lg_pss" 'BEGIN { printf "%.2f", a / b }')"
    row "spreadlab" "$label" "$cores" "$sl_pss" "$ratio" \
      "$(printf '%.1f' "$(kv wall_s "$sl_line")")" "$(kv packing_fraction "$sl_line")" \
      "$(kv coordination "$sl_line")" ""
    row "LIGGGHTS" "$label" "$cores" "$lg_pss" "-" "$(printf '%.1f' "$lg_loop_s")" \
      "$(kv packing_fraction "$lg_line")" "$(kv coordination "$lg_line")" "$lg_note"
  done
done
# Control: the cohesive LIGGGHTS law with the whitelisted (optimised) rolling model cdt, to show
# how much of the cohesive LIGGGHTS time is its generic kernel. Not the same rolling law.
run_liggghts control "$settled" "$steps" 1 1 cdt
row "LIGGGHTS" "yes, cdt" 1 "$lg_pss" "-" "$(printf '%.1f' "$lg_loop_s")" \
  "$(kv packing_fraction "$lg_line")" "$(kv coordination "$lg_line")" \
  "control: rolling cdt (whitelisted), not our law${lg_note:+; $lg_note}"
echo
echo "per-core ratio s/L: spreadlab particle-steps/s per core over LIGGGHTS's, same cores and" \
  "cohesion (> 1: spreadlab faster). Z: touching pairs x 2 / particles, from positions."

# ---- Part 2: packing from the same initial state ---------------------------------------------
inserted="$work/inserted"
"$tool" export --particles "$particles" --out "$inserted" >/dev/null ||
  fail "export of the inserted bed failed"
simulated="$(awk -v s="$settle_compare_steps" -v d="$dt" 'BEGIN { printf "%.4g", s * d }')"
echo
echo "packing from the same initial state: the inserted (unsettled) bed of $particles particles," \
  "$settle_compare_steps steps ($simulated s simulated) in each code, no cohesion, 2 cores"
run_spreadlab "$inserted" "$settle_compare_steps" 2 0
run_liggghts settle_compare "$inserted" "$settle_compare_steps" 2 0
printf "%-10s %8s %12s %8s %12s  %s\n" "code" "packing" "height um" "Z" "wall s" "note"
printf "%-10s %8s %12.1f %8s %12.1f  %s\n" "spreadlab" "$(kv packing_fraction "$sl_line")" \
  "$(awk -v h="$(kv bed_height_m "$sl_line")" 'BEGIN { print 1e6 * h }')" \
  "$(kv coordination "$sl_line")" "$(kv wall_s "$sl_line")" ""
printf "%-10s %8s %12.1f %8s %12.1f  %s\n" "LIGGGHTS" "$(kv packing_fraction "$lg_line")" \
  "$(awk -v h="$(kv bed_height_m "$lg_line")" 'BEGIN { print 1e6 * h }')" \
  "$(kv coordination "$lg_line")" "$lg_loop_s" "$lg_note"
if ((quick)); then
  echo "(--quick: too few steps for the bed to settle; this checks the plumbing only)"
fi
echo
echo "total ${SECONDS} s"
echo "notes: one gamman/gammat (per unit effective mass) matches our dashpot only for the median" \
  "pair; LIGGGHTS starts without contact history (the data file has none); SJKR is not our DMT" \
  "adhesion (no pull-off, no range beyond contact), so the cohesive rows compare speed only."
