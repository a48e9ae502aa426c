#!/usr/bin/env bash
# HTTP load test: /healthz against POST /cmm/estimate (N = 16) with the same duration and
# connections, on loopback, against a release build started here on a free port.
#
#   benches/load.sh                      # 10 s per run, 16 connections, 2 wrk threads
#   DURATION=20s CONNECTIONS=32 benches/load.sh
#   RUST_LOG=warn,cmm_accuracy=info benches/load.sh   # without per-request log lines
#
# Prints both request rates, their ratio and the latency percentiles of each run.
set -euo pipefail
cd "$(dirname "$0")/.."

DURATION="${DURATION:-10s}"
CONNECTIONS="${CONNECTIONS:-16}"
THREADS="${THREADS:-2}"

if ! command -v wrk >/dev/null 2>&1; then
    echo "installing wrk (Debian package)" >&2
    if [ "$(id -u)" -eq 0 ]; then SUDO=""; else SUDO="sudo"; fi
    $SUDO apt-get update -qq
    $SUDO apt-get install -y -qq wrk >/dev/null
fi

cargo build --release --quiet --bin cmm-accuracy

log="$(mktemp)"
RUST_LOG="${RUST_LOG:-info}" ./target/release/cmm-accuracy serve --addr 127.0.0.1:0 \
    --log-format json >"$log" 2>&1 &
server=$!
trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; rm -f "$log"' EXIT

# shellcheck source=benches/wait_listening.sh
. benches/wait_listening.sh
addr="$(wait_listening "$log")"
if [ -z "$addr" ]; then
    echo "server did not start:" >&2
    cat "$log" >&2
    exit 1
fi
curl -sf "http://$addr/healthz" >/dev/null

run() {
    # $1: label, rest: wrk arguments
    local label="$1"
    shift
    local out
    out="$(wrk -t"$THREADS" -c"$CONNECTIONS" -d"$DURATION" --latency "$@")"
    echo "== $label" >&2
    echo "$out" >&2
    local rps p50 p99 errors
    rps="$(echo "$out" | awk '/^Requests\/sec:/ {print $2}')"
    p50="$(echo "$out" | awk '$1 == "50%" {print $2}')"
    p99="$(echo "$out" | awk '$1 == "99%" {print $2}')"
    errors="$(echo "$out" | awk '/Non-2xx or 3xx responses:/ {print $5}')"
    echo "$rps $p50 $p99 ${errors:-0}"
}

read -r health_rps health_p50 health_p99 health_errors < <(run "GET /healthz" "http://$addr/healthz")
read -r est_rps est_p50 est_p99 est_errors < <(run "POST /cmm/estimate (N = 16)" \
    -s benches/load_estimate.lua "http://$addr/cmm/estimate")

ratio="$(awk -v a="$est_rps" -v b="$health_rps" 'BEGIN { printf "%.2f", a / b }')"
echo
echo "duration $DURATION per run, $CONNECTIONS connections, $THREADS wrk threads, $(nproc) CPUs"
printf '%-28s %12s %10s %10s %8s\n' "endpoint" "requests/s" "p50" "p99" "non-2xx"
printf '%-28s %12s %10s %10s %8s\n' "GET /healthz" "$health_rps" "$health_p50" "$health_p99" "$health_errors"
printf '%-28s %12s %10s %10s %8s\n' "POST /cmm/estimate N=16" "$est_rps" "$est_p50" "$est_p99" "$est_errors"
echo "estimate / healthz request rate: $ratio"
