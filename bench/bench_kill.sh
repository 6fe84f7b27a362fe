#!/usr/bin/env bash
# kill -9 at random moments during invert, stats, simulate (with its snapshot), sweep and
# calibrate, then the checks of a record that survived (README, "Hardening"): after each kill
#   - the database passes PRAGMA integrity_check;
#   - once opened again, the killed run is `interrupted` (or `done`, if the kill came after its
#     commit: counted as missed) and no run is left `running`;
#   - no statistic (layer, layer set, DEM row, calibration) belongs to a run that is not done;
#   - the command's output file is absent or whole (the undisturbed run's bytes);
# and the command, run again on the same database, finishes with the undisturbed run's result
# (its output's SHA-256, its statistics, γ̂). invert and stats are run again after each kill;
# simulate too; sweep and calibrate go on from the DEM runs they had committed, killed again
# several times before they may finish, as a user would restart them.
# Then one rank of an MPI sweep is killed: Open MPI aborts the job, the cases committed stay,
# the others show as interrupted, and the same command run again completes only those.
#
# Usage: bench/bench_kill.sh [--quick]   (default 50 kills per command; --quick: 2, no
#                                         calibrate, smaller sweeps: CTest's run, 2-3 minutes)
# A kill counts once it hits a running process; a moment after the run's end is a miss (that run
# is checked as a run after a kill would be) and another moment is drawn.
# Builds nothing: it expects build/spreadlab; BUILD_DIR overrides the build folder; KILLS
# overrides the kills per command; SEED the random moments; ONLY a comma list of the parts to run
# (invert,stats,simulate,sweep,calibrate,mpi; default all).
set -euo pipefail

source "$(dirname "${BASH_SOURCE[0]}")/common.sh" "$@"
exe="$build/spreadlab"
need_exe "$exe" "cmake --build build"
need_cmd sqlite3 sqlite3
need_cmd mpirun openmpi-bin
need_cmd jq jq
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1
kills="${KILLS:-$( ((quick)) && echo 2 || echo 50)}"
RANDOM="${SEED:-7}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
tiny="$root/examples/spread_blade45_ti64_tiny.toml"
settle="$root/examples/settle_ti64_tiny.toml"
calib="$root/examples/calib_blade45_tiny.toml"
failures=0
# wanted PART: whether ONLY (if set) names it.
wanted() { [[ -z "${ONLY:-}" || ",$ONLY," == *",$1,"* ]]; }
fail() {
  echo "FAIL: $*" >&2
  failures=$((failures + 1))
}
q() { sqlite3 "$1" "$2"; }

# check_record DB: the invariants that hold after any kill.
check_record() {
  local db=$1
  [[ -f "$db" ]] || return 0
  [[ "$(q "$db" 'PRAGMA integrity_check')" == ok ]] || fail "$db: integrity_check"
  "$exe" db runs --db "$db" >/dev/null 2>&1 || fail "$db: cannot be opened after the kill"
  [[ "$(q "$db" "SELECT count(*) FROM runs WHERE status = 'running'")" == 0 ]] ||
    fail "$db: a run is left running"
  local orphans
  orphans=$(q "$db" "SELECT count(*) FROM (SELECT run_id FROM layers UNION ALL
    SELECT run_id FROM layer_sets UNION ALL SELECT run_id FROM dem_runs UNION ALL
    SELECT run_id FROM calibrations) s JOIN runs r ON r.id = s.run_id WHERE r.status <> 'done'")
  [[ "$orphans" == 0 ]] || fail "$db: $orphans statistics of runs not done"
}

# kill_at SECONDS CMD…: runs CMD, kill -9 after SECONDS; returns 0 if the kill hit it running.
kill_at() {
  local t=$1
  shift
  "$@" >/dev/null 2>"$work/last_err" &
  local pid=$!
  sleep "$t"
  if kill -9 "$pid" 2>/dev/null; then
    wait "$pid" 2>/dev/null || true
    return 0
  fi
  wait "$pid" 2>/dev/null || true
  return 1
}

# moment T: sets `mom` to a random moment in [0, 1.1 T] (T the undisturbed wall time, seconds):
# half of them uniform, half in the last fifth, where the outputs and the final transaction are
# written. It must run in this shell, not in $(…): bash reseeds RANDOM in every subshell, and
# SEED would then not fix the moments.
moment() {
  local a=$RANDOM b=$RANDOM
  mom=$(awk -v t="$1" -v a="$a" -v b="$b" \
    'BEGIN { u = a / 32768; printf "%.3f", (b % 2 ? u * 1.1 * t : t * (0.8 + 0.3 * u)) }')
}

min_of() { awk -v a="$1" -v b="$2" 'BEGIN { print (b < a ? b : a) }'; }
elapsed() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { printf "%.2f", b - a }'; }

echo "bench_kill  commit $(git -C "$root" describe --always --dirty 2>/dev/null || echo unknown)  cores $(nproc)  $kills kills per command"
printf '%-10s %8s %6s %7s %9s %s\n' command attempts hit missed checks result
total_hit=0

# One command killed over and over on one database, each time run again to the end (or, for
# sweep and calibrate, after every `chain` kills).
#   bench_one NAME CHAIN OUTPUT RESULT_SQL CMD…   (CMD runs in $work/NAME, with --db k.sqlite)
bench_one() {
  local name=$1 chain=$2 output=$3 result_sql=$4
  shift 4
  wanted "$name" || return 0
  local dir="$work/$name" ref="$work/$name-ref"
  mkdir -p "$dir" "$ref"
  local t0
  t0=$(date +%s.%N)
  (cd "$ref" && "$@" --db ref.sqlite >/dev/null 2>&1) || { fail "$name: undisturbed run failed"; return; }
  local t_ref
  t_ref=$(elapsed "$t0")
  # A command that starts afresh each time is timed once more on the database it has made (the
  # state every attempt but the first meets), and the shorter time is T.
  if ((chain == 1)); then
    t0=$(date +%s.%N)
    (cd "$ref" && "$@" --db ref.sqlite >/dev/null 2>&1) || { fail "$name: undisturbed rerun failed"; return; }
    t_ref=$(min_of "$t_ref" "$(elapsed "$t0")")
  fi
  local t_undisturbed=$t_ref
  local ref_sha ref_result
  ref_sha=$(sha "$ref/$output")
  ref_result=$(q "$ref/ref.sqlite" "$result_sql")
  # Until `kills` kills have hit a running process (a moment after its end is a miss, and the
  # run that ended by itself is checked like a run after a kill); at most 6 × kills attempts.
  local hit=0 missed=0 checks=0 ok=1 k=0 in_chain=0 finished
  while ((hit < kills && k < 6 * kills)); do
    k=$((k + 1))
    finished=0
    moment "$t_ref"
    if (cd "$dir" && kill_at "$mom" "$@" --db k.sqlite); then
      hit=$((hit + 1))
      in_chain=$((in_chain + 1))
    else
      missed=$((missed + 1))
      finished=1
      # The run ended before `mom`: for a command that starts afresh each time, T is at most that
      # (a machine busier at the reference run than now would otherwise make most moments late).
      if ((chain == 1)); then t_ref=$(min_of "$t_ref" "$mom"); fi
    fi
    local before=$failures
    check_record "$dir/k.sqlite"
    local s
    s=$(sha "$dir/$output")
    [[ "$s" == absent || "$s" == "$ref_sha" ]] || fail "$name: attempt $k left a partial $output"
    checks=$((checks + 1))
    if ((finished || in_chain >= chain || hit == kills)); then
      rm -f "$dir/$output"
      if ! (cd "$dir" && "$@" --db k.sqlite >/dev/null 2>"$work/last_err"); then
        fail "$name: the run after attempt $k failed: $(cat "$work/last_err")"
      fi
      [[ "$(sha "$dir/$output")" == "$ref_sha" ]] || fail "$name: run after attempt $k: output differs"
      local got
      got=$(q "$dir/k.sqlite" "$result_sql")
      [[ "$got" == "$ref_result" ]] || fail "$name: run after attempt $k: result '$got', undisturbed '$ref_result'"
      check_record "$dir/k.sqlite"
      checks=$((checks + 1))
      # A sweep or calibration run again skips what is done: the next chain starts afresh.
      if ((chain > 1)); then rm -rf "$dir/k.sqlite" "$dir/k.sqlite-wal" "$dir/k.sqlite-shm" \
        "$dir/spreadlab-cache" "$dir/spreadlab-out"; fi
      in_chain=0
    fi
    ((failures == before)) || ok=0
  done
  ((hit == kills)) || { fail "$name: $hit of $kills kills hit a running process in $k attempts"; ok=0; }
  total_hit=$((total_hit + hit))
  printf '%-10s %8d %6d %7d %9d %s   (undisturbed %s s)\n' "$name" "$k" "$hit" "$missed" \
    "$checks" "$( ((ok)) && echo ok || echo FAIL)" "$t_undisturbed"
}

# Inputs: frames large enough that invert takes a measurable time, a depth map for stats.
(cd "$work" && "$exe" xray synth --random --nx 400 --ny 300 --frames 24 --seed 5 -o frames.h5 \
  --db setup.sqlite --quiet)
(cd "$work" && "$exe" invert --frames frames.h5 -o depth.h5 --db setup.sqlite --quiet)

last_layer="SELECT printf('%.12g %.12g', s.mean_um, s.variance_um2) FROM layer_stats s
  JOIN layers l ON l.id = s.layer_id ORDER BY l.id DESC LIMIT 1"
bench_one invert 1 depth.h5 "$last_layer" \
  "$exe" invert --frames "$work/frames.h5" -o depth.h5 --threads 1 --quiet
bench_one stats 1 stats.json "$last_layer" \
  "$exe" stats "$work/depth.h5" --json stats.json --threads 1 --quiet
bench_one simulate 1 settle.h5 \
  "SELECT printf('%d %d', d.particles, d.steps) FROM dem_runs d ORDER BY d.run_id DESC LIMIT 1" \
  "$exe" simulate "$settle" -o settle.h5 --threads 1 --quiet
sweep_chain=$( ((quick)) && echo 2 || echo 5)
sweep_gammas=$( ((quick)) && echo 0.16 || echo 0.04,0.16,0.64)
bench_one sweep "$sweep_chain" none \
  "SELECT group_concat(sha256, ' ') FROM (SELECT l.sha256 FROM layers l JOIN dem_runs d ON
   d.run_id = l.run_id JOIN runs r ON r.id = d.run_id WHERE r.status = 'done'
   GROUP BY d.surface_energy_mj_m2 ORDER BY d.surface_energy_mj_m2)" \
  "$exe" sweep "$tiny" --set "dem.surface_energy=$sweep_gammas" --threads 1 --quiet
if ((quick)); then
  echo "calibrate  (full mode only: some minutes a run)"
else
  bench_one calibrate "$sweep_chain" none \
    "SELECT printf('%.12g', gamma_hat_mj_m2) FROM calibrations ORDER BY id DESC LIMIT 1" \
    "$exe" calibrate "$calib" --threads 1 --quiet
fi

# One rank of an MPI sweep killed once the first case is committed.
if wanted mpi; then
  mpi_dir="$work/mpi"
  mkdir -p "$mpi_dir"
  mpi_gammas=$( ((quick)) && echo 0.04,0.16,0.64 || echo 0.02,0.04,0.08,0.16,0.32,0.64)
  n_mpi=$(tr ',' '\n' <<<"$mpi_gammas" | wc -l)
  mpi_sweep=(sweep "$tiny" --set "dem.surface_energy=$mpi_gammas" --threads 1 --quiet --db m.sqlite)
  (cd "$mpi_dir" && mpirun -n 2 "$exe" "${mpi_sweep[@]}" >/dev/null 2>"$work/mpi_err") &
  mpi_pid=$!
  victim=""
  for _ in $(seq 1 600); do
    sleep 0.1
    if [[ -f "$mpi_dir/m.sqlite" ]] &&
      [[ "$(q "$mpi_dir/m.sqlite" "SELECT count(*) FROM runs WHERE command = 'simulate' AND status = 'done'" 2>/dev/null)" -ge 1 ]]; then
      for p in $(pgrep -f "spreadlab sweep" || true); do
        if tr '\0' '\n' <"/proc/$p/environ" 2>/dev/null | grep -qx 'OMPI_COMM_WORLD_RANK=1'; then victim=$p; fi
      done
      [[ -n "$victim" ]] && break
    fi
  done
  mpi_ok=1
  if [[ -z "$victim" ]]; then
    fail "mpi: no rank 1 found running after the first committed case"
    mpi_ok=0
    wait "$mpi_pid" || true
  else
    kill -9 "$victim"
    if wait "$mpi_pid"; then fail "mpi: the job did not abort when a rank died"; mpi_ok=0; fi
    # mpirun may return before the ranks it killed are gone: the record is checked once they are.
    for _ in $(seq 1 100); do pgrep -f "spreadlab sweep.*m.sqlite" >/dev/null || break; sleep 0.1; done
    check_record "$mpi_dir/m.sqlite"
    done_before=$(q "$mpi_dir/m.sqlite" "SELECT count(*) FROM runs WHERE command = 'simulate' AND status = 'done'")
    interrupted=$(q "$mpi_dir/m.sqlite" "SELECT count(*) FROM runs WHERE status = 'interrupted'")
    (cd "$mpi_dir" && mpirun -n 2 "$exe" "${mpi_sweep[@]}" >/dev/null 2>"$work/mpi_err") ||
      { fail "mpi: the sweep run again failed: $(cat "$work/mpi_err")"; mpi_ok=0; }
    done_after=$(q "$mpi_dir/m.sqlite" "SELECT count(*) FROM runs WHERE command = 'simulate' AND status = 'done'")
    ran=$(q "$mpi_dir/m.sqlite" "SELECT count(*) FROM runs WHERE command = 'simulate' AND parent_id = (SELECT max(id) FROM runs WHERE command = 'sweep')")
    [[ "$done_after" == "$n_mpi" ]] || { fail "mpi: $done_after of $n_mpi cases done after the second run"; mpi_ok=0; }
    [[ "$ran" == $((n_mpi - done_before)) ]] || { fail "mpi: the second run ran $ran cases, $((n_mpi - done_before)) were missing"; mpi_ok=0; }
    check_record "$mpi_dir/m.sqlite"
    printf '%-10s %8d %6d %7d %9s %s   (%s cases committed before the kill, %s runs interrupted)\n' \
      "mpi rank" 1 1 0 - "$( ((mpi_ok)) && echo ok || echo FAIL)" "$done_before" "$interrupted"
    total_hit=$((total_hit + 1))
  fi
fi

printf 'SUMMARY\tkill\t%d kills survived\t%d failures\n' "$total_hit" "$failures"
((failures == 0))
