#!/usr/bin/env bash
# DEM stress scenes (examples/stress/*.toml), one `spreadlab simulate` at a time with one thread,
# each into its own temporary database: very soft and very stiff contacts at the step the code
# derives, user steps near and above the critical one, surface energy up to 100 mJ/m², a size
# ratio of 10, particles dropped from height onto a bed, impacts at 2 and 5 m/s, and a blade at
# 1 m/s. One row per scene: what it stresses, the expected and the actual outcome, wall seconds,
# particles, steps, the final state's largest overlap / radius and speed, and a note (the
# scene's own result, or the error line of a refusal).
#
# Outcomes:
#   finite   exit 0, and the final snapshot has every position and velocity finite, every
#            particle inside the box (tolerance: the largest radius; periodic axes unchecked; a
#            spreading run's box is the engine's domain, the box's size beyond each face), no
#            pair or plate overlap of a radius or more, the speed below 10 v_ref (v_ref: the
#            largest imposed speed — collision, tool — or √(2·9.81 m/s²·box height), whichever
#            is larger), the run recorded `done`; a collision's pair still in its order along x
#            (not passed through each other)
#   refused  non-zero exit with exactly one stderr line, "spreadlab: error: …", that names a
#            key (table.key) or the scene file, names no key the scene format lacks, and
#            matches the scene's stated pattern (e.g. the critical step for an over-critical dt),
#            the run recorded `failed`
#   FAIL     anything else: a signal, a timeout (a hang), sanitizer or abort text, NaN, a
#            particle outside the box, an unclear or multi-line error — or an outcome other than
#            the one the table below expects
#
# Usage: bench/bench_dem_stress.sh [--quick]   (--quick: the small scenes, under a minute;
#                                               default: those and larger/longer variants)
# Builds nothing: it expects build/spreadlab; BUILD_DIR overrides the build folder. Exits 1 if
# any scene FAILs. TIMEOUT_S overrides the time allowed each scene (60 s quick, 600 s full).
set -euo pipefail

source "$(dirname "${BASH_SOURCE[0]}")/common.sh" "$@"
exe="$build/spreadlab"
need_exe "$exe" "cmake --build build"
need_cmd sqlite3 sqlite3
need_cmd h5dump hdf5-tools
need_cmd jq jq
need_cmd timeout coreutils
timeout_s="${TIMEOUT_S:-$( ((quick)) && echo 60 || echo 600)}"
stress="$root/examples/stress"

# The scenes: modes (q: --quick, f: full), name, scene file, expected outcome, what it
# stresses, the pattern a refusal's line must match ('-': none), and --set overrides.
scenes=(
  "qf|soft_k0.0034|soft_settle.toml|refused|k_N 0.0034 N/m, derived dt|an overlap reached [0-9.]+ radii|"
  "qf|soft_k0.034|soft_settle.toml|finite|k_N 0.034 N/m, derived dt|-|dem.stiffness_n_m=0.034"
  "f|soft_k0.00034|soft_settle.toml|refused|k_N 0.00034 N/m, derived dt|an overlap reached [0-9.]+ radii|dem.stiffness_n_m=0.00034"
  "qf|stiff_k34|stiff_settle.toml|finite|k_N 34 N/m, derived dt|-|"
  "f|stiff_k3400|stiff_settle.toml|finite|k_N 3400 N/m, 300 p, 0.02 s|-|dem.stiffness_n_m=3400 scene.particles=300"
  "qf|dt_near_critical|dt_over_critical.toml|finite|dt_s 4.7e-6 s = 0.97 critical|-|dem.dt_s=4.7e-6"
  "qf|dt_over_critical|dt_over_critical.toml|refused|dt_s 1e-5 s > critical|critical step [0-9.e+-]+ s.*dem\.dt_factor|"
  "qf|stiff_dt_over_crit|stiff_dt_over_critical.toml|refused|k_N*100, default's dt_s|critical step [0-9.e+-]+ s.*dem\.dt_factor|"
  "qf|dt_factor_over_crit|soft_settle.toml|refused|dt_factor 0.7, soft k_N|critical step [0-9.e+-]+ s.*dem\.dt_factor|dem.dt_factor=0.7"
  "qf|gamma100_k0.34|cohesive100_settle.toml|refused|gamma 100 mJ/m2, k_N 0.34|radii \\(4πγ/k_N\\); raise dem\\.stiffness_n_m|"
  "qf|gamma100_k34|cohesive100_stiff_settle.toml|finite|gamma 100 mJ/m2, k_N 34|-|"
  "f|gamma100_k34_long|cohesive100_stiff_settle.toml|finite|gamma 100, k_N 34, 1500 p|-|scene.particles=1500 settle.max_time_s=0.05"
  "qf|gamma10_k0.34|cohesive100_settle.toml|finite|gamma 10 mJ/m2, k_N 0.34|-|dem.surface_energy=10"
  "qf|pulloff_gamma100|pulloff100.toml|refused|DMT pull-off, 100 mJ/m2|raise dem\\.stiffness_n_m|"
  "qf|pulloff_g100_k34|pulloff100.toml|finite|DMT pull-off, 100 mJ/m2, k_N 34|-|dem.stiffness_n_m=34"
  "qf|size_ratio_10|size_ratio10_settle.toml|finite|radii 4.4-44 um|-|"
  "f|size_ratio_10_large|size_ratio10_settle.toml|finite|radii 4.4-44 um, 1500 p|-|scene.particles=1500 scene.width_x_um=800 scene.width_y_um=800"
  "qf|drop_6mm|drop_tall_settle.toml|finite|1000 particles from ~6 mm|-|"
  "f|drop_21mm|drop_tall_settle.toml|finite|1500 p from 21 mm, 0.12 mm box|-|scene.particles=1500 scene.width_x_um=120 scene.width_y_um=120"
  "qf|impact_1ms|collision_5ms.toml|finite|head-on at 1 m/s, k_N 0.34|-|scene.speed_mm_s=1000"
  "qf|impact_2ms|collision_5ms.toml|refused|head-on at 2 m/s, k_N 0.34|more than the radius|scene.speed_mm_s=2000"
  "qf|impact_5ms|collision_5ms.toml|refused|head-on at 5 m/s, k_N 0.34|more than the radius.*raise dem\\.stiffness_n_m|"
  "f|impact_5ms_stiff|collision_5ms.toml|finite|head-on at 5 m/s, k_N 34|-|dem.stiffness_n_m=34"
  "qf|spread_1ms|spread_1ms.toml|finite|blade45 at 1000 mm/s|-|"
  "qf|spread_200mms|spread_1ms.toml|finite|blade45 at 200 mm/s|-|tool.speed_mm_s=200"
  "f|spread_1ms_gamma1.28|spread_1ms.toml|finite|blade45 1000 mm/s, gamma 1.28|-|dem.surface_energy=1.28"
  "f|spread_1ms_k34|spread_1ms.toml|finite|blade45 1000 mm/s, k_N 34|-|dem.stiffness_n_m=34 scene.final_max_time_s=0.01"
)

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# Every key the scene format has: the spread defaults' and (below) each run's recorded config.
"$exe" config defaults spread | awk '
  /^\[/ { gsub(/[][]/, ""); t = $1; next }
  /^[a-z_]+ *=/ { print t "." $1 }' >"$work/keys.txt"

# h5col FILE DATASET: the dataset's numbers, one a line, in $work/DATASET.col.
h5col() {
  h5dump -y -w 0 -m '%.17g' -d "/$2" -o "$work/$2.txt" "$1" >/dev/null
  tr -s ', \t' '\n\n\n' <"$work/$2.txt" | sed '/^$/d' >"$work/$2.col"
}

# The final snapshot ($1) checked against the box ($2: lo x y z, hi x y z in m, periodic flags
# 0/1); $3 = 1 for a collision, whose particles 0 and 1 (by id) must still be in their order
# along x. Prints: particles non_finite outside max_overlap_ratio max_speed_m_s swapped.
check_snapshot() {
  local snap=$1 box=$2 pair=$3 d
  for d in id position_m velocity_m_s radius_m; do h5col "$snap" "$d"; done
  # One row per particle (id x y z vx vy vz r), sorted by z for the pair sweep.
  paste -d ' ' "$work/id.col" <(paste -d ' ' - - - <"$work/position_m.col") \
    <(paste -d ' ' - - - <"$work/velocity_m_s.col") "$work/radius_m.col" |
    sort -g -k4,4 | awk -v box="$box" -v pair="$pair" '
    function bad(s) { return s ~ /[nN][aA][nN]|[iI][nN][fF]/ }
    BEGIN { split(box, b, " ") }
    {
      n++
      if (bad($0)) { nonfinite++; next }
      m++; x[m] = $2; y[m] = $3; z[m] = $4; r[m] = $8
      s = sqrt($5 * $5 + $6 * $6 + $7 * $7); if (s > smax) smax = s
      if ($8 > rmax) rmax = $8
      if ($1 == 0) x0 = $2
      if ($1 == 1) x1 = $2
    }
    END {
      for (i = 1; i <= m; i++) {
        for (a = 1; a <= 3; a++) {
          c = (a == 1 ? x[i] : a == 2 ? y[i] : z[i])
          if (!b[6 + a] && (c < b[a] - rmax || c > b[3 + a] + rmax)) { outside++; break }
        }
        if (z[i] < r[i] && (r[i] - z[i]) / r[i] > ovl) ovl = (r[i] - z[i]) / r[i]  # the plate
      }
      lx = b[4] - b[1]; ly = b[5] - b[2]
      for (i = 1; i <= m; i++) {
        for (j = i + 1; j <= m && z[j] - z[i] < 2 * rmax; j++) {
          dx = x[j] - x[i]; dy = y[j] - y[i]; dz = z[j] - z[i]
          if (b[7]) dx -= lx * int(dx / lx + (dx > 0 ? 0.5 : -0.5))  # nearest image
          if (b[8]) dy -= ly * int(dy / ly + (dy > 0 ? 0.5 : -0.5))
          rs = r[i] + r[j]
          if (dx > rs || dx < -rs || dy > rs || dy < -rs) continue
          d2 = dx * dx + dy * dy + dz * dz
          if (d2 >= rs * rs) continue
          o = (rs - sqrt(d2)) / (r[i] < r[j] ? r[i] : r[j])
          if (o > ovl) ovl = o
        }
      }
      swapped = (pair && m == 2 && x0 > x1) ? 1 : 0  # particle 0 starts at the smaller x
      printf "%d %d %d %.3g %.3g %d\n", n, nonfinite, outside + 0, ovl, smax, swapped
    }'
}

# The box of a finished run ($1 kind, $2 run JSON, $3 recorded config JSON): "lo hi periodic".
box_of() {
  local kind=$1 json=$2 config=$3
  case "$kind" in
    spread)
      # The bed's box (lo, hi, periodic flags) widened to the engine's own domain, the box's
      # size beyond each face, where it stops a run: a fast tool throws particles over the
      # back wall and up (those past the ceiling, half a height up, are removed and counted).
      h5col "$(jq -r .bed_path "$json")" box
      paste -s -d ' ' "$work/box.col" | awk '{
        for (a = 1; a <= 3; ++a) {
          if ($(a + 6) != 0) continue
          len = $(a + 3) - $a
          $a = sprintf("%.17g", $a - len); $(a + 3) = sprintf("%.17g", $(a + 3) + len)
        }
        print }' ;;
    settle)
      # dem::BuildScene: a lattice of spacing 2.2 r_max, x and y periodic, (layers + 2) spacings
      # and r_max tall; r_max is the largest radius drawn (none is removed in a settle).
      local rmax
      rmax=$(sort -g "$work/radius_m.col" | tail -1)
      jq -r --arg rmax "$rmax" '.scene | [.width_x_um, .width_y_um, .particles] | @tsv' \
        <<<"$config" | awk -v rmax="$rmax" '{
          wx = 1e-6 * $1; wy = 1e-6 * $2; s = 2.2 * rmax
          nx = int(wx / s); if (nx < 1) nx = 1; ny = int(wy / s); if (ny < 1) ny = 1
          layers = int(($3 + nx * ny - 1) / (nx * ny))
          printf "0 0 0 %.17g %.17g %.17g 1 1 0\n", wx, wy, (layers + 2) * s + rmax }' ;;
    *)  # collision, pulloff: a cube of 20 median radii
      jq -r '.scene.median_radius_um' <<<"$config" |
        awk '{ h = 20e-6 * $1; printf "0 0 0 %.17g %.17g %.17g 0 0 0\n", h, h, h }' ;;
  esac
}

echo "bench_dem_stress  commit $(git -C "$root" describe --always --dirty 2>/dev/null || echo unknown)  cores $(nproc)  $( ((quick)) && echo quick || echo full)  threads 1  timeout ${timeout_s} s a scene"
fmt='%-20s %-31s %-8s %-8s %7s %9s %9s %9s %9s  %s\n'
printf "$fmt" scene stresses expected outcome wall_s particles steps ovl/r v_max_m/s note
n_run=0 n_finite=0 n_refused=0 n_fail=0
t_all0=$(date +%s.%N)
for row in "${scenes[@]}"; do
  IFS='|' read -r modes id file expect what pattern overrides <<<"$row"
  if ((quick)); then [[ $modes == *q* ]] || continue; else [[ $modes == *f* ]] || continue; fi
  n_run=$((n_run + 1))
  scene="$stress/$file"
  kind=$(sed -n 's/^kind *= *"\([a-z]*\)".*/\1/p' "$scene")
  w="$work/$id"
  mkdir -p "$w"
  out="$w/x.h5"
  [[ $kind == spread ]] && out="$w/out"  # the spread scene's -o is a folder
  sets=()
  for o in $overrides; do sets+=(--set "$o"); done
  t0=$(date +%s.%N)
  set +e
  (cd "$w" && timeout -k 10 "$timeout_s" "$exe" simulate "$scene" --threads 1 --db "$w/runs.sqlite" \
    -o "$out" --quiet --json "$w/result.json" "${sets[@]}") >"$w/stdout" 2>"$w/stderr"
  rc=$?
  set -e
  t1=$(date +%s.%N)
  wall=$(awk -v a="$t0" -v b="$t1" 'BEGIN { printf "%.2f", b - a }')
  outcome="" why="" note="" particles="-" steps="-" ovl="-" vmax="-"
  status=$(sqlite3 "$w/runs.sqlite" "SELECT status FROM runs ORDER BY id DESC LIMIT 1" 2>/dev/null || true)
  config=$(sqlite3 "$w/runs.sqlite" "SELECT config_json FROM runs ORDER BY id DESC LIMIT 1" 2>/dev/null || true)
  [[ -n $config ]] || config='{}'
  if read -r p s < <(sqlite3 -separator ' ' "$w/runs.sqlite" \
      "SELECT particles, steps FROM dem_runs ORDER BY run_id DESC LIMIT 1" 2>/dev/null) && [[ -n ${p:-} ]]; then
    particles=$p steps=$s
  fi
  err_lines=$(grep -c . "$w/stderr" || true)
  if ((rc == 124 || rc == 137)); then
    outcome=FAIL why="no end within ${timeout_s} s (hang?)"
  elif ((rc == 126 || rc == 127)); then
    outcome=FAIL why="could not run $exe (exit $rc)"
  elif ((rc > 128)); then
    outcome=FAIL why="killed by signal $((rc - 128))"
  elif grep -qE 'Sanitizer|runtime error:|terminate called|Assertion|Segmentation fault|core dumped|double free|corrupted' "$w/stderr"; then
    outcome=FAIL why="sanitizer/abort text on stderr: $(grep -m1 -E 'Sanitizer|runtime error:|terminate called|Assertion|Segmentation|core dumped|double free|corrupted' "$w/stderr")"
  elif ((rc == 0)); then
    if [[ $kind == spread ]]; then
      snap=$(jq -r .snapshot_path "$w/result.json")
      imposed=$(jq -r '.tool.speed_mm_s / 1000' <<<"$config")
    else
      snap="$out"
      imposed=$( [[ $kind == collision ]] && jq -r '.scene.speed_mm_s / 1000' <<<"$config" || echo 0)
    fi
    if [[ $status != done ]]; then
      outcome=FAIL why="exit 0 but the run is recorded '$status'"
    elif [[ ! -s $snap ]]; then
      outcome=FAIL why="exit 0 but no snapshot $snap"
    else
      # The radii first (box_of reads them for the settle's box), then the bound and the check.
      h5col "$snap" radius_m
      box=$(box_of "$kind" "$w/result.json" "$config")
      bound=$(awk -v box="$box" -v v="$imposed" 'BEGIN { split(box, b, " ")
        f = sqrt(2 * 9.81 * (b[6] - b[3])); printf "%.4g", 10 * (v > f ? v : f) }')
      n_snap=""
      read -r n_snap nonfinite outside ovl vmax swapped < <(check_snapshot "$snap" "$box" \
        "$([[ $kind == collision ]] && echo 1 || echo 0)") || true
      if [[ -z $n_snap || -z $box ]]; then
        outcome=FAIL why="the snapshot $snap or the box could not be read"
      elif [[ $kind != spread && $n_snap != "$particles" ]]; then
        outcome=FAIL why="the snapshot holds $n_snap particles, the run $particles"
      elif ((nonfinite > 0)); then
        outcome=FAIL why="$nonfinite particles with a non-finite position, velocity or radius"
      elif ((outside > 0)); then
        outcome=FAIL why="$outside particles outside the box $box"
      elif awk -v o="$ovl" 'BEGIN { exit !(o >= 1) }'; then
        outcome=FAIL why="an overlap of $ovl radii in the final state"
      elif awk -v s="$vmax" -v b="$bound" 'BEGIN { exit !(s > b) }'; then
        outcome=FAIL why="speed $vmax m/s above the bound $bound m/s"
      elif ((swapped)); then
        outcome=FAIL why="the pair passed through each other (x order swapped), yet restitution $(jq -r '.restitution | .*1000 | round / 1000' "$w/result.json") reported"
      else
        outcome=finite
      fi
      vmax="$vmax<$bound"
    fi
    case "$kind" in
      settle) note=$(jq -r '"bed \(.bed_height_um | round) µm, φ \(.packing_fraction * 1000 | round / 1000)" + (if .converged then "" else ", not settled" end)' "$w/result.json") ;;
      collision) note=$(jq -r '"e = \(.restitution * 10000 | round / 10000)"' "$w/result.json") ;;
      pulloff) note=$(jq -r '"F/4πγr = \(.pull_off_ratio * 10000 | round / 10000)"' "$w/result.json") ;;
      spread) note=$(jq -r '"deposited \(.deposited), removed \(.removed), bed \(.bed_wall_s * 10 | round / 10) s"' "$w/result.json") ;;
    esac
    if [[ -s $w/stderr ]]; then note="$note; stderr: $(head -c 200 "$w/stderr" | tr '\n' ' ')"; fi
  else
    line=$(head -1 "$w/stderr")
    note=$(sed '/^$/d' "$w/stderr" | head -c 400 | paste -s -d '/' -)
    # Every table.key the line names must be a key of the scene format.
    jq -r 'paths(scalars) | map(tostring) | join(".")' <<<"$config" >>"$work/keys.txt" 2>/dev/null || true
    unknown=""
    for k in $(grep -oE '\b(scene|dem|tool|settle|output)\.[a-z_]+' <<<"$line" | sort -u); do
      grep -qxF "$k" "$work/keys.txt" || unknown="$unknown $k"
    done
    if ((err_lines != 1)); then
      outcome=FAIL why="exit $rc with $err_lines stderr lines"
    elif [[ $line != "spreadlab: error: "* ]]; then
      outcome=FAIL why="exit $rc; the error line is not 'spreadlab: error: …'"
    elif ! grep -qE '\b(scene|dem|tool|settle|output)\.[a-z_]+' <<<"$line" && [[ $line != *"$scene"* ]]; then
      outcome=FAIL why="exit $rc; the error names no input key or file"
    elif [[ -n $unknown ]]; then
      outcome=FAIL why="exit $rc; the error names key(s) the scene format lacks:$unknown"
    elif [[ $pattern != - ]] && ! grep -qE "$pattern" <<<"$line"; then
      outcome=FAIL why="exit $rc; the error does not match /$pattern/"
    elif [[ $status != failed ]]; then
      outcome=FAIL why="exit $rc but the run is recorded '${status:-nowhere}'"
    else
      outcome=refused
    fi
  fi
  if [[ $outcome != FAIL && $outcome != "$expect" ]]; then
    why="$outcome, expected $expect"
    outcome=FAIL
  fi
  case "$outcome" in
    finite) n_finite=$((n_finite + 1)) ;;
    refused) n_refused=$((n_refused + 1)) ;;
    FAIL) n_fail=$((n_fail + 1)); note="${why}${note:+ | $note}" ;;
  esac
  printf "$fmt" "$id" "$what" "$expect" "$outcome" "$wall" "$particles" "$steps" "$ovl" "$vmax" "$note"
done
t_all1=$(date +%s.%N)
total=$(awk -v a="$t_all0" -v b="$t_all1" 'BEGIN { printf "%.0f", b - a }')
printf 'SUMMARY\tdem_stress\t%s\t%s\n' "$n_run scenes in $total s" \
  "$n_finite finite, $n_refused refused, $n_fail failed"
((n_fail == 0))
