#!/usr/bin/env bash
# Fuzzes the file readers: `scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]` (default 60 s, every
# target). Native targets (libFuzzer with ASan and UBSan, built in build/fuzz with clang): bvh,
# weights. Python targets (atheris, tests/fuzz/fuzz_readers.py): track_npz, track_csv, openpose,
# coco, mediapipe, caliscope. Each starts from its seeds in tests/fuzz/corpus/<target> and grows a
# working corpus in build/fuzz/corpus/<target>; an input that crashes, hangs (over 10 s) or runs
# out of memory is saved in build/fuzz/artifacts/<target>/. Prints each target's executions,
# crashes and corpus size; exits 1 if any target failed. FUZZ_ARGS adds libFuzzer flags, e.g.
# FUZZ_ARGS=-runs=1000000 stops each target after that many executions if it comes first.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

seconds="${1:-60}"
shift || true
native=(bvh weights)
python_targets=(track_npz track_csv openpose coco mediapipe caliscope)
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=("${native[@]}" "${python_targets[@]}")

is_native() { [[ " ${native[*]} " == *" $1 "* ]]; }
for t in "${targets[@]}"; do
  is_native "$t" || [[ " ${python_targets[*]} " == *" $t "* ]] || { echo "fuzz.sh: unknown target '$t'" >&2; exit 2; }
done

needs_build=0
for t in "${targets[@]}"; do is_native "$t" && needs_build=1; done
if [ "$needs_build" = 1 ]; then
  [ -f build/fuzz/build.ninja ] || CXX=clang++ cmake -S . -B build/fuzz -G Ninja -DGRAMMAR_FUZZ=ON >/dev/null
  cmake --build build/fuzz -j 2 >/dev/null
fi
py="${PYTHON:-python3}"  # with the grammar package and atheris installed

# Hang: over 10 s on one input. Memory: 2 GiB of resident memory, and no single allocation over it.
common=(-timeout=10 -rss_limit_mb=2048 -max_total_time="$seconds" -print_final_stats=1 ${FUZZ_ARGS:-})
failed=0
printf '%-10s %12s %8s %16s\n' target executions crashes "corpus (files/bytes)"
for t in "${targets[@]}"; do
  work="build/fuzz/corpus/$t" artifacts="build/fuzz/artifacts/$t/" log="build/fuzz/logs/$t.log"
  mkdir -p "$work" "$artifacts" "$(dirname "$log")"
  stamp="build/fuzz/logs/$t.start" && touch "$stamp"
  args=("${common[@]}" -artifact_prefix="$artifacts" "$work" "tests/fuzz/corpus/$t")
  rc=0
  if is_native "$t"; then
    dict=(); [ -f "native/fuzz/$t.dict" ] && dict=(-dict="native/fuzz/$t.dict")
    "build/fuzz/native/fuzz/fuzz_$t" "${dict[@]}" "${args[@]}" >"$log" 2>&1 || rc=$?
  else
    "$py" tests/fuzz/fuzz_readers.py "$t" "${args[@]}" >"$log" 2>&1 || rc=$?
  fi
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' | tail -1 || true)
  [ -n "$execs" ] || execs=$(grep -o '^#[0-9]*' "$log" | tr -d '#' | tail -1 || true)
  crashes=$(find "$artifacts" -type f -newer "$stamp" | wc -l)  # this run's only
  files=$(find "$work" "tests/fuzz/corpus/$t" -type f | wc -l)
  bytes=$(find "$work" "tests/fuzz/corpus/$t" -type f -printf '%s\n' | awk '{s += $1} END {print s + 0}')
  printf '%-10s %12s %8s %16s\n' "$t" "${execs:-?}" "$crashes" "$files/$bytes"
  if [ "$rc" -ne 0 ] || [ "$crashes" -ne 0 ]; then
    failed=1
    echo "fuzz.sh: $t failed (exit $rc); see $log and $artifacts" >&2
    grep -m3 -E 'ERROR|SUMMARY|Uncaught|Traceback' "$log" >&2 || true
  fi
done
exit "$failed"
