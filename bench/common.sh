# Sourced by the bench scripts (`source "$(dirname "${BASH_SOURCE[0]}")/common.sh" "$@"`):
# the repository's folders, the --quick flag, and checks of what a script needs. Sets here,
# root, build (BUILD_DIR overrides it), name (the script's) and quick (0 or 1).
name="$(basename "${BASH_SOURCE[1]}" .sh)"
here="$(cd "$(dirname "${BASH_SOURCE[1]}")" && pwd)"
root="$(cd "$here/.." && pwd)"
build="${BUILD_DIR:-$root/build}"
[[ -d "$build" ]] && build="$(cd "$build" && pwd)"  # absolute: the scripts change folders
quick=0
for arg in "$@"; do
  case "$arg" in
    --quick) quick=1 ;;
    *) echo "usage: bench/$name.sh [--quick]" >&2; exit 2 ;;
  esac
done

# need_exe PATH HOW: stops (exit 2) unless PATH is executable; HOW says how to build it.
need_exe() {
  [[ -x "$1" ]] || { echo "$name: $1 not found; this script builds nothing: $2" >&2; exit 2; }
}
# need_cmd COMMAND PACKAGE: stops (exit 2) unless COMMAND is on the PATH.
need_cmd() {
  command -v "$1" >/dev/null 2>&1 ||
    { echo "$name: '$1' not found; install it with: apt-get install -y $2" >&2; exit 2; }
}
# sha FILE: the SHA-256 of an output ("absent" if there is none); of a JSON report, of its
# content but the run's id (a partial or damaged JSON file gives "partial"; needs jq).
sha() {
  if [[ ! -f "$1" ]]; then echo absent
  elif [[ "$1" == *.json ]]; then
    { jq -cS 'del(.run_id)' "$1" 2>/dev/null || echo partial; } | sha256sum | cut -c1-64
  else sha256sum "$1" | cut -c1-64; fi
}
