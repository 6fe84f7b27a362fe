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
