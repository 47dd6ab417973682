#!/usr/bin/env bash
# Builds the fuzz targets and runs each for a fixed time, one after another (not part of CI:
# too slow). Usage: fuzz/run.sh [SECONDS_PER_TARGET] [TARGET...]   (default 60 s, all targets)
#
# Tool: cargo-fuzz (libFuzzer via libfuzzer-sys) on the stable toolchain, which accepts the
# -Z flags cargo-fuzz passes (sanitizer-coverage, AddressSanitizer) with RUSTC_BOOTSTRAP=1.
# Each target gets: AddressSanitizer, debug assertions (integer overflow panics), an RSS limit
# of 2 GiB (out-of-memory), a 10 s limit per input (hangs). Seeds are cut from ../shared/data
# by make_seeds.py at each run; the grown corpus stays in fuzz/corpus/<target>/ (ignored by
# git), crashing inputs land in fuzz/artifacts/<target>/, logs in fuzz/logs/.
# Environment: SHARPHDR_DATA (default <repo>/../shared/data), FUZZ_RSS_MB (2048),
# FUZZ_TIMEOUT_S (10), FUZZ_SANITIZER (address; "none" runs about twice as fast).
set -euo pipefail

secs=${1:-60}
shift || true
here=$(cd "$(dirname "$0")" && pwd)
root=$(dirname "$here")
data=${SHARPHDR_DATA:-$root/../shared/data}
rss=${FUZZ_RSS_MB:-2048}
per_input=${FUZZ_TIMEOUT_S:-10}
san=${FUZZ_SANITIZER:-address}
all=(exif decode radiance times response_csv params)
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=("${all[@]}")
export RUSTC_BOOTSTRAP=1

if ! cargo fuzz --version >/dev/null 2>&1; then
    echo "installing cargo-fuzz from crates.io" >&2
    cargo install cargo-fuzz --locked --version 0.13.2
fi
echo "tool: $(cargo fuzz --version), $(rustc --version) with RUSTC_BOOTSTRAP=1, sanitizer $san"

cd "$root"
# cargo fuzz build takes at most one target name: build them all when several are asked
one=()
[ ${#targets[@]} -eq 1 ] && one=("${targets[0]}")
cargo fuzz build --fuzz-dir fuzz -a -s "$san" "${one[@]}"
bin_dir=$here/target/x86_64-unknown-linux-gnu/release

rm -rf "$here/seeds"
python3 "$here/make_seeds.py" "$data" "$here/seeds"
mkdir -p "$here/logs"

summary=()
for t in "${targets[@]}"; do
    mkdir -p "$here/corpus/$t" "$here/artifacts/$t" "$here/seeds/$t"
    log=$here/logs/$t.log
    before=$(ls "$here/artifacts/$t" | wc -l)
    start=$(date +%s)
    # keep going after a finding: each crash / OOM / hang is saved and the run continues
    # (fork mode with one worker), until the time is up
    set +e
    "$bin_dir/$t" -fork=1 -ignore_crashes=1 -ignore_ooms=1 -ignore_timeouts=1 \
        -max_total_time="$secs" -rss_limit_mb="$rss" -malloc_limit_mb="$rss" \
        -timeout="$per_input" -print_final_stats=1 \
        -artifact_prefix="$here/artifacts/$t/" \
        "$here/corpus/$t" "$here/seeds/$t" >"$log" 2>&1
    rc=$?
    set -e
    took=$(( $(date +%s) - start ))
    after=$(ls "$here/artifacts/$t" | wc -l)
    # fork mode prints "#N: cov: C ft: F corp: ... exec/s: E oom/timeout/crash: a/b/c"
    last=$(grep -E '^#[0-9]+: cov: ' "$log" | tail -n 1)
    execs=$(sed -E 's/^#([0-9]+):.*/\1/' <<<"$last")
    cov=$(sed -E 's/.* cov: ([0-9]+).*/\1/' <<<"$last")
    ft=$(sed -E 's/.* ft: ([0-9]+).*/\1/' <<<"$last")
    otc=$(sed -E 's|.*oom/timeout/crash: ([0-9/]+).*|\1|' <<<"$last")
    corp=$(ls "$here/corpus/$t" | wc -l)
    line=$(printf '%-13s %5ss %10s execs  cov %5s  ft %6s  corpus %5s  oom/timeout/crash %-8s  new artifacts %s (rc %s)' \
        "$t" "$took" "${execs:-?}" "${cov:-?}" "${ft:-?}" "$corp" "${otc:-?}" "$((after - before))" "$rc")
    echo "$line"
    summary+=("$line")
done
echo
echo "summary ($secs s per target; artifacts in fuzz/artifacts/<target>/, logs in fuzz/logs/)"
printf '%s\n' "${summary[@]}"
