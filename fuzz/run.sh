#!/bin/bash
# Runs every fuzz target for BUDGET seconds each (default 600), one after another, on the
# corpora of seed.sh (run it first), with libFuzzer's memory bound (2 GiB RSS, a 2 GiB
# single allocation) and a 10 s bound per input. Needs the nightly toolchain and
# cargo-fuzz (`cargo install cargo-fuzz`). A crash, leak, timeout or out-of-memory
# leaves its input in fuzz/artifacts/<target>/ and makes the run fail. Prints one line
# per target: executions, coverage, corpus.
#   fuzz/run.sh [BUDGET] [TARGET...]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")"
BUDGET=${1:-600}
shift || true
TARGETS=${*:-yaml profile_csv cdr pile checkpoint mcap}
cargo +nightly fuzz build -O >&2
# Fallible allocations (try_reserve) return an error as in a release build, instead of
# AddressSanitizer stopping the run at them; an infallible one that fails still aborts.
export ASAN_OPTIONS=${ASAN_OPTIONS:-allocator_may_return_null=1}
fail=0
for t in $TARGETS; do
  mkdir -p "corpus/$t" "artifacts/$t"
  log=$(mktemp)
  if cargo +nightly fuzz run -O "$t" "corpus/$t" -- -max_total_time="$BUDGET" \
      -rss_limit_mb=2048 -malloc_limit_mb=2048 -timeout=10 -print_final_stats=1 \
      > "$log" 2>&1; then res=ok; else res=FAILED; fail=1; fi
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo ?)
  peak=$(grep -o 'stat::peak_rss_mb: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo ?)
  cov=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | grep -o '[0-9]*' || echo ?)
  echo "$t: $res, $execs inputs in ${BUDGET} s, coverage $cov edges, corpus $(ls "corpus/$t" | wc -l) files, peak RSS ${peak} MB"
  [ $res = ok ] || tail -40 "$log" >&2
  rm -f "$log"
done
exit $fail
