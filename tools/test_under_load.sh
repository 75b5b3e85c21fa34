#!/usr/bin/env bash
# `make test-loaded`: the whole suite (as `make test` runs it) while N busy loops (default: one per core) compete
# for the CPU, so that timing-dependent tests show themselves. The loops are started here and always stopped.
set -u
cd "$(dirname "${BASH_SOURCE[0]}")/.."
VPY="${VPY:-.venv/bin/python}"
n="${PIP_LOAD_PROCESSES:-$(nproc)}"
pids=()
for _ in $(seq "$n"); do "$VPY" -c "while True: pass" & pids+=("$!"); done
trap 'kill "${pids[@]}" 2>/dev/null; wait "${pids[@]}" 2>/dev/null' EXIT
echo "[test-loaded] $n busy loop(s) running: ${pids[*]}"
start=$(date +%s)
PIP_TEST_STRICT=1 AMENT_PREFIX_PATH="$PWD/.venv" "$VPY" -m pytest test -rs -p no:cacheprovider "$@"
rc=$?
echo "[test-loaded] exit $rc after $(( $(date +%s) - start )) s with $n busy loop(s)"
exit $rc
