#!/usr/bin/env bash
# Bit-identity check for refactorings: run a candidate binary and a baseline binary with default
# settings on dev evaluation cases (as eval/bench.py's run_sharphdr calls it) and on `simulate`,
# and `cmp` every output. Baseline outputs are cached under $CACHE (per baseline binary).
#
# usage: tools/bitcheck.sh CANDIDATE_BINARY [BASELINE_BINARY] [EVAL_DIR]
#   env CASES="Desk-levin5 ..." to choose cases; CACHE=dir for the baseline's outputs.
set -euo pipefail
cand=$(readlink -f "$1")
base=$(readlink -f "${2:-/work/base/sharphdr}")
eval_dir=${3:-/work/evaldev}
cases=${CASES:-"Desk-levin5 MtTamWest-levin5 memorial-levin5 StillLife-levin5 Desk-camera3 Grace_Cathedral-camera3 Desk-static5 StillLife-static5"}
cache=${CACHE:-/tmp/bitcheck-base-$(sha1sum "$base" | cut -c1-12)}
work=$(mktemp -d /tmp/bitcheck-cand.XXXXXX)
mkdir -p "$cache"
fail=0

merge_case() { # BINARY CASE_DIR OUT_DIR
    local bin=$1 case=$2 out=$3 files times
    mkdir -p "$out"
    files=$(python3 -c "import json,sys;print(' '.join(sys.argv[1]+'/'+f['file'] for f in json.load(open(sys.argv[1]+'/truth.json'))['frames']))" "$case")
    local args=()
    if [[ $files != *.jpg* ]]; then
        times=$(tr -d ' \n' <"$case/times.txt")
        args=(--times "$times")
    fi
    # shellcheck disable=SC2086
    nice -n 15 "$bin" merge $files -o "$out/result.exr" --response "$out/response.csv" "${args[@]}" \
        >"$out/stdout.txt" 2>"$out/stderr.txt"
}

simulate() { # BINARY OUT_DIR
    local bin=$1 out=$2 gt="$eval_dir/Desk-levin5/gt.exr"
    nice -n 15 "$bin" simulate "$gt" -o "$out/sim-png" --max-side 320 --shake 0,9,5 --frames 3 --seed 3 >/dev/null
    nice -n 15 "$bin" simulate "$gt" -o "$out/sim-jpg" --max-side 320 --format jpg --frames 3 --seed 1 >/dev/null
}

compare() { # A B LABEL
    if cmp -s "$1" "$2"; then echo "same  $3"; else echo "DIFF  $3"; fail=1; fi
}

for c in $cases; do
    if [[ ! -f $cache/$c/result.exr ]]; then merge_case "$base" "$eval_dir/$c" "$cache/$c"; fi
    merge_case "$cand" "$eval_dir/$c" "$work/$c"
    compare "$cache/$c/result.exr" "$work/$c/result.exr" "$c result.exr"
    compare "$cache/$c/response.csv" "$work/$c/response.csv" "$c response.csv"
done
if [[ -z ${NO_SIM:-} ]]; then
    if [[ ! -d $cache/sim-png ]]; then simulate "$base" "$cache"; fi
    simulate "$cand" "$work"
    for d in sim-png sim-jpg; do
        for f in "$cache/$d"/*; do compare "$f" "$work/$d/$(basename "$f")" "$d/$(basename "$f")"; done
    done
fi
rm -rf "$work"
if [[ $fail == 0 ]]; then echo "bitcheck: all identical"; else echo "bitcheck: DIFFERENCES"; exit 1; fi
