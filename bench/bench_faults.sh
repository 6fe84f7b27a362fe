#!/usr/bin/env bash
# Faults injected while writing (README, "Hardening"): a disk that fills up and a read-only
# folder, while an HDF5 output is written and while the run commits to SQLite.
#   - Disk full: each command runs under a file-size limit (RLIMIT_FSIZE, with SIGXFSZ ignored,
#     so that a write past the limit fails with EFBIG as it would with ENOSPC), swept from a
#     few KiB to more than the run writes, so that the failing write falls in turn in the HDF5
#     output, the database's write-ahead log and its checkpoint; and, where this user may mount
#     one (root), a small tmpfs that really fills (ENOSPC), holding the output folder or the
#     database.
#   - Read-only: the output folder, the database's folder, and the database file.
# After each: exit status 0 with the output whole (the undisturbed run's bytes) and the run done,
# or a non-zero exit with one message, every file left in the output folder whole (the
# undisturbed run's bytes: nothing half-written, no temporary file), the run marked failed (or, if the database itself could not be written,
# interrupted once opened again), no statistic of it, and PRAGMA integrity_check ok. Each kind of
# fault must have been hit at least once (an HDF5 write and a database write that failed).
#
# Usage: bench/bench_faults.sh [--quick]   (--quick: fewer sizes, CTest's run)
# Builds nothing: it expects build/spreadlab; BUILD_DIR overrides the build folder.
set -euo pipefail

source "$(dirname "${BASH_SOURCE[0]}")/common.sh" "$@"
exe="$build/spreadlab"
need_exe "$exe" "cmake --build build"
need_cmd sqlite3 sqlite3
need_cmd jq jq
work="$(mktemp -d)"
mounted=()
cleanup() {
  for m in "${mounted[@]}"; do umount "$m" 2>/dev/null || true; done
  rm -rf "$work"
}
trap cleanup EXIT
failures=0
fail() {
  echo "FAIL: $*" >&2
  failures=$((failures + 1))
}
q() { sqlite3 "$1" "$2"; }

echo "bench_faults  commit $(git -C "$root" describe --always --dirty 2>/dev/null || echo unknown)  cores $(nproc)"
(cd "$work" && "$exe" xray synth --random --nx 160 --ny 120 --frames 6 --seed 4 -o frames.h5 \
  --db base.sqlite --quiet)
(cd "$work" && "$exe" invert --frames frames.h5 -o depth.h5 --db base.sqlite --quiet)
# FAULTS_LIGHT=1 (the sanitizer build's CTest run, where the DEM is slow): the collision scene
# for simulate, and no concurrent sweeps (the inverts and stats still run at once).
light="${FAULTS_LIGHT:-0}"
if ((light)); then
  settle="$root/examples/collision.toml --set output.snapshot=true"
else
  settle="$root/examples/settle_ti64_tiny.toml"
fi
base_last=$(q "$work/base.sqlite" "SELECT max(id) FROM runs")

# The commands, each writing one output file OUT in folder $out (an HDF5 file but for stats).
declare -A cmd out_name
cmd[invert]="invert --frames $work/frames.h5 -o \$out/depth.h5 --threads 1 --quiet"
out_name[invert]=depth.h5
cmd[stats]="stats $work/depth.h5 --json \$out/stats.json --threads 1 --quiet"
out_name[stats]=stats.json
cmd[simulate]="simulate $settle -o \$out/snap.h5 --threads 1 --quiet"
out_name[simulate]=snap.h5
names=(invert stats simulate)

# Undisturbed references.
declare -A ref_sha
for n in "${names[@]}"; do
  d="$work/ref-$n"
  mkdir -p "$d/out"
  cp "$work/base.sqlite" "$d/r.sqlite"
  c=${cmd[$n]//\$out/$d/out}
  (cd "$d" && eval "\"$exe\" $c --db r.sqlite") >/dev/null 2>&1 || fail "$n: undisturbed run failed"
  ref_sha[$n]=$(sha "$d/out/${out_name[$n]}")
done

# check NAME DIR DB STATUS ERRFILE: the invariants after one faulted run; prints its outcome.
hit_h5=0 hit_db=0 hit_ro=0 ran=0 whole=0 refused=0
check() {
  local n=$1 dir=$2 db=$3 rc=$4 err=$5 o="$2/out/${out_name[$1]}"
  ran=$((ran + 1))
  local last
  last=$(q "$db" "SELECT max(id) FROM runs")
  "$exe" db runs --db "$db" >/dev/null 2>&1 || { fail "$n: database unreadable after the fault"; return; }
  [[ "$(q "$db" 'PRAGMA integrity_check')" == ok ]] || fail "$n: integrity_check failed"
  local status
  status=$(q "$db" "SELECT status FROM runs WHERE id = $last")
  if ((rc == 0)); then
    whole=$((whole + 1))
    [[ "$(sha "$o")" == "${ref_sha[$n]}" ]] || fail "$n: exit 0 but the output is not whole"
    [[ "$status" == done ]] || fail "$n: exit 0 but the run is $status"
    return
  fi
  refused=$((refused + 1))
  [[ "$(wc -l <"$err")" == 1 ]] || fail "$n: not one message: $(cat "$err")"
  if grep -q "internal error\|Sanitizer\|runtime error" "$err"; then fail "$n: $(cat "$err")"; fi
  # Whatever is left is whole: a file of the undisturbed run, with its bytes (an output
  # renamed into place before a later write failed), never a part or a temporary file.
  local f
  for f in "$dir"/out/* "$dir"/out/.[!.]*; do
    [[ -e "$f" ]] || continue
    [[ "$(sha "$f")" == "$(sha "$work/ref-$n/out/$(basename "$f")")" ]] ||
      fail "$n: a failed run left a partial $(basename "$f")"
  done
  # Failed, or (the database itself could not be written) interrupted once opened again; done
  # only if the failure came after the commit, in writing the --json report, as it says.
  if [[ "$last" == "$base_last" ]]; then
    grep -q "database" "$err" || fail "$n: no run recorded, and no database error: $(cat "$err")"
  elif [[ "$status" == done ]]; then
    grep -q "is recorded as done, but" "$err" || fail "$n: a failed run is 'done': $(cat "$err")"
  elif [[ "$status" != failed && "$status" != interrupted ]]; then
    fail "$n: a failed run is '$status': $(cat "$err")"
  fi
  local stats
  stats=$(q "$db" "SELECT count(*) FROM (SELECT run_id FROM layers UNION ALL SELECT run_id FROM
    dem_runs) s JOIN runs r ON r.id = s.run_id WHERE r.status <> 'done'")
  [[ "$stats" == 0 ]] || fail "$n: $stats statistics of a failed run"
  if grep -q "database" "$err"; then hit_db=$((hit_db + 1)); else hit_h5=$((hit_h5 + 1)); fi
}

# run_limited NAME KIB: one run under a file-size limit.
run_limited() {
  local n=$1 kib=$2 d="$work/fsize-$1-$2"
  mkdir -p "$d/out"
  cp "$work/base.sqlite" "$d/f.sqlite"
  local c=${cmd[$n]//\$out/$d/out}
  set +e
  (cd "$d" && bash -c "trap '' XFSZ; ulimit -f $kib; exec \"$exe\" $c --db f.sqlite" \
    >/dev/null 2>"$d/err")
  local rc=$?
  set -e
  check "$n" "$d" "$d/f.sqlite" "$rc" "$d/err"
}

if ((quick)); then sizes=(8 64 200 600 1500 4000); else
  sizes=(4 8 16 24 32 48 64 96 128 160 200 256 320 400 512 640 800 1024 1280 1600 2048 3000 4096 8192)
fi
for n in "${names[@]}"; do
  for kib in "${sizes[@]}"; do run_limited "$n" "$kib"; done
done
fsize_runs=$ran

# A real full disk: a small tmpfs, where this user may mount one.
tmpfs_runs=0
if mkdir -p "$work/probe" && mount -t tmpfs -o size=64k tmpfs "$work/probe" 2>/dev/null; then
  umount "$work/probe"
  if ((quick)); then tsizes=(16 96 400); else tsizes=(8 16 32 64 96 128 192 256 400 640 1024 2048); fi
  for n in "${names[@]}"; do
    for kib in "${tsizes[@]}"; do
      for where in output database; do
        d="$work/tmpfs-$n-$kib-$where"
        mkdir -p "$d/disk"
        mount -t tmpfs -o "size=${kib}k" tmpfs "$d/disk"
        mounted+=("$d/disk")
        if [[ $where == output ]]; then
          ln -s disk "$d/out"
          cp "$work/base.sqlite" "$d/t.sqlite"
          db="$d/t.sqlite"
        else
          mkdir -p "$d/out"
          db="$d/disk/t.sqlite"
          if ! cp "$work/base.sqlite" "$db" 2>/dev/null; then  # the database alone fills it
            umount "$d/disk"
            continue
          fi
        fi
        c=${cmd[$n]//\$out/$d/out}
        set +e
        (cd "$d" && eval "\"$exe\" $c --db \"$db\"" >/dev/null 2>"$d/err")
        rc=$?
        set -e
        if [[ $where == database ]]; then
          # Room again to open and check it, as the user would make.
          mount -o remount,size=64m "$d/disk"
        fi
        check "$n" "$d" "$db" "$rc" "$d/err"
        tmpfs_runs=$((tmpfs_runs + 1))
      done
    done
  done
  tmpfs_note="$tmpfs_runs runs on a full tmpfs"
else
  tmpfs_note="no tmpfs (mounting needs root here): RLIMIT_FSIZE only"
fi

# Read-only: the output folder; the database's folder; the database file. As root, permissions
# do not stop writes: the folders are then read-only bind mounts in a private mount namespace.
ro_run() {
  local n=$1 what=$2 d="$work/ro-$1-$2"
  mkdir -p "$d/out" "$d/dbdir"
  cp "$work/base.sqlite" "$d/dbdir/r.sqlite"
  local c=${cmd[$n]//\$out/$d/out} target
  case $what in
    output) target="$d/out" ;;
    dbdir) target="$d/dbdir" ;;
    dbfile) target="$d/dbdir/r.sqlite" ;;
  esac
  set +e
  if [[ $(id -u) == 0 ]]; then
    unshare -m bash -c "mount --bind '$target' '$target' && mount -o remount,ro,bind '$target' &&
      cd '$d' && exec \"$exe\" $c --db dbdir/r.sqlite" >/dev/null 2>"$d/err"
  else
    chmod a-w "$target"
    (cd "$d" && eval "\"$exe\" $c --db dbdir/r.sqlite") >/dev/null 2>"$d/err"
    chmod u+w "$target"
  fi
  local rc=$?
  set -e
  ((rc != 0)) || fail "$n: wrote into a read-only $what"
  hit_ro=$((hit_ro + 1))
  check "$n" "$d" "$d/dbdir/r.sqlite" "$rc" "$d/err"
}
ro_runs=0
for n in "${names[@]}"; do
  for what in output dbdir dbfile; do
    [[ $n == stats && $what == output ]] && continue  # stats writes only to the database
    ro_run "$n" "$what"
    ro_runs=$((ro_runs + 1))
  done
done

# Writers at once on one database: two sweeps and, meanwhile, inverts and stats in a loop. None
# may fail, and no "database is locked" may reach the user.
tiny="$root/examples/spread_blade45_ti64_tiny.toml"
cw="$work/concurrent"
mkdir -p "$cw"
if ((quick)); then g1=0.04 g2=0.16 loops=4; else g1=0.02,0.04,0.08 g2=0.16,0.32,0.64 loops=20; fi
writer() {  # a sweep, or (light) inverts and stats in a loop, into the shared database
  if ((light)); then
    for ((j = 0; j < loops; j++)); do
      "$exe" invert --frames "$work/frames.h5" -o "w$1-$j.h5" --threads 1 --quiet --db c.sqlite &&
        "$exe" stats "w$1-$j.h5" --quiet --db c.sqlite || return 1
    done
  else
    "$exe" sweep "$tiny" --set "dem.surface_energy=$2" --threads 1 --quiet --db c.sqlite
  fi
}
(cd "$cw" && writer 1 "$g1" >/dev/null 2>sweep1.err) &
p1=$!
(cd "$cw" && writer 2 "$g2" >/dev/null 2>sweep2.err) &
p2=$!
small_ok=0
for ((k = 0; k < loops; k++)); do
  (cd "$cw" && "$exe" invert --frames "$work/frames.h5" -o "d$k.h5" --threads 1 --quiet \
    --db c.sqlite 2>>small.err && "$exe" stats "d$k.h5" --quiet --db c.sqlite 2>>small.err) &&
    small_ok=$((small_ok + 1))
done
rc1=0 rc2=0
wait "$p1" || rc1=$?
wait "$p2" || rc2=$?
((rc1 == 0 && rc2 == 0)) || fail "concurrent sweeps: exit $rc1 and $rc2: $(cat "$cw"/sweep*.err)"
((small_ok == loops)) || fail "concurrent inverts: $small_ok of $loops finished: $(cat "$cw/small.err")"
if grep -qi "locked\|busy" "$cw"/*.err; then fail "a lock reached the user: $(cat "$cw"/*.err)"; fi
[[ "$(q "$cw/c.sqlite" 'PRAGMA integrity_check')" == ok ]] || fail "concurrent: integrity_check"
concurrent_runs=$(q "$cw/c.sqlite" "SELECT count(*) FROM runs WHERE status = 'done'")
not_done=$(q "$cw/c.sqlite" "SELECT count(*) FROM runs WHERE status <> 'done'")
((not_done == 0)) || fail "concurrent: $not_done runs not done"

printf '%-34s %6s\n' fault runs
printf '%-34s %6d\n' "file-size limit (EFBIG)" "$fsize_runs" "full tmpfs (ENOSPC)" "$tmpfs_runs" \
  "read-only folder or file" "$ro_runs" "concurrent writers: runs done" "$concurrent_runs"
printf '%-34s %6d\n' "  finished whole" "$whole" "  refused cleanly" "$refused" \
  "  of them in an HDF5/JSON write" "$hit_h5" "  of them in a database write" "$hit_db"
echo "($tmpfs_note)"
((hit_h5 > 0)) || fail "no fault fell in an output write"
((hit_db > 0)) || fail "no fault fell in a database write"
printf 'SUMMARY\tfaults\t%d faults injected\t%d failures\n' "$ran" "$failures"
((failures == 0))
