#!/usr/bin/env bash
# Runs one libFuzzer target over its kept corpus: run_fuzz.sh TARGET WORK_DIR CORPUS_DIR [flags].
# New inputs are written to WORK_DIR, never to the kept corpus; a finding is written to
# WORK_DIR/findings/ and the run fails (libFuzzer's exit status).
set -euo pipefail
target=$1 work=$2 corpus=$3
shift 3
mkdir -p "$work/corpus" "$work/findings"
exec "$target" "$@" -artifact_prefix="$work/findings/" "$work/corpus" "$corpus"
