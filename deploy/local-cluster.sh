#!/usr/bin/env bash
# Three replicas of the release binary on loopback ports behind HAProxy (Debian package,
# installed if missing), a bounded load through the balancer with wrk, and one replica killed
# (SIGKILL) in the middle of the run. Reports the requests served, the failed requests
# (target 0), p50/p99 latency, and HAProxy's retry and redispatch counts; exits non-zero when
# a request failed. The same HAProxy policy as deploy/compose.yaml (deploy/haproxy/common.cfg).
#
#   deploy/local-cluster.sh
#   DURATION=30 CONNECTIONS=32 deploy/local-cluster.sh
#   KILL_SIGNAL=TERM deploy/local-cluster.sh          # a graceful stop instead of a crash
#   CMM_BIN=target/release/cmm-accuracy deploy/local-cluster.sh   # skip the cargo build
#
# Traffic stays on 127.0.0.1. Every process started here is stopped on exit.
set -euo pipefail
cd "$(dirname "$0")/.."

REPLICAS="${REPLICAS:-3}"
DURATION="${DURATION:-20}"          # seconds of load
CONNECTIONS="${CONNECTIONS:-16}"
THREADS="${THREADS:-2}"
KILL_SIGNAL="${KILL_SIGNAL:-KILL}"
DISTRIBUTION_CSV="${DISTRIBUTION_CSV:-../shared/data/spmd/bsmp1-trip-starts-2013-04.csv}"

need() {
    # $1: command, $2: Debian package
    if ! command -v "$1" >/dev/null 2>&1; then
        echo "installing $2 (Debian package)" >&2
        if [ "$(id -u)" -eq 0 ]; then SUDO=""; else SUDO="sudo"; fi
        $SUDO apt-get update -qq
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "$2" >/dev/null
    fi
}
need haproxy haproxy
need wrk wrk
need curl curl

if [ -z "${CMM_BIN:-}" ]; then
    cargo build --release --quiet --bin cmm-accuracy
    CMM_BIN=target/release/cmm-accuracy
fi

work="$(mktemp -d)"
pids=()
cleanup() {
    for pid in "${pids[@]}"; do
        kill "$pid" 2>/dev/null || true
    done
    for pid in "${pids[@]}"; do
        wait "$pid" 2>/dev/null || true
    done
    rm -rf "$work"
}
trap cleanup EXIT

# One distribution file, read-only, shared by every replica.
traffic_args=()
if [ -f "$DISTRIBUTION_CSV" ]; then
    "$CMM_BIN" ingest --quiet --out "$work/distribution.ctd" "$DISTRIBUTION_CSV" >/dev/null
    chmod 0444 "$work/distribution.ctd"
    traffic_args=(--traffic "$work/distribution.ctd")
    distribution="$(basename "$DISTRIBUTION_CSV") -> distribution.ctd (read-only, shared)"
else
    echo "note: $DISTRIBUTION_CSV not found; the replicas use the embedded synthetic distribution" >&2
    distribution="embedded synthetic-ann-arbor-v1"
fi

# Replicas on free loopback ports (port 0; the chosen address is in the first log line).
addrs=()
replica_pids=()
for i in $(seq 1 "$REPLICAS"); do
    RUST_LOG=warn,cmm_accuracy=info "$CMM_BIN" serve --addr 127.0.0.1:0 --log-format json \
        "${traffic_args[@]}" >"$work/replica$i.log" 2>&1 &
    pids+=("$!")
    replica_pids[i]=$!
done
# shellcheck source=benches/wait_listening.sh
. benches/wait_listening.sh
for i in $(seq 1 "$REPLICAS"); do
    addr="$(wait_listening "$work/replica$i.log")"
    if [ -z "$addr" ]; then
        echo "replica $i did not start:" >&2
        cat "$work/replica$i.log" >&2
        exit 1
    fi
    addrs[i]="$addr"
done

free_port() {
    local port
    for port in $(seq "$1" $(($1 + 200))); do
        if ! (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null; then
            echo "$port"
            return
        fi
    done
    echo "no free port from $1" >&2
    exit 1
}
lb_port="$(free_port 18080)"
stats_port="$(free_port $((lb_port + 1)))"

{
    echo "backend cmm"
    for i in $(seq 1 "$REPLICAS"); do
        echo "    server replica$i ${addrs[i]} check"
    done
    echo
    echo "listen stats"
    echo "    bind 127.0.0.1:$stats_port"
    echo "    stats enable"
    echo "    stats uri /stats"
} >"$work/backend.cfg"
CMM_LB_BIND="127.0.0.1:$lb_port" CMM_LB_SOCKET="$work/haproxy.sock" \
    haproxy -db -f deploy/haproxy/common.cfg -f "$work/backend.cfg" >"$work/haproxy.log" 2>&1 &
pids+=("$!")
haproxy_pid=$!

# HAProxy's CSV statistics: "pxname,svname,...,status,..." (column names in the header line).
stats() {
    curl -s "http://127.0.0.1:$stats_port/stats;csv"
}
stat_field() {
    # $1: server or BACKEND, $2: column name
    stats | awk -F, -v sv="$1" -v col="$2" '
        NR == 1 { for (i = 1; i <= NF; i++) { name = $i; sub(/^# /, "", name); c[name] = i } next }
        $1 == "cmm" && $2 == sv { print $(c[col]) }'
}
up_count() {
    stats | awk -F, '$1 == "cmm" && $2 ~ /^replica/ && $18 ~ /^UP/' | wc -l
}
up=0
for _ in $(seq 1 100); do
    up="$(up_count 2>/dev/null)" || up=0
    [ "$up" -eq "$REPLICAS" ] && break
    sleep 0.1
done
if [ "$up" -ne "$REPLICAS" ]; then
    echo "HAProxy did not see $REPLICAS healthy replicas:" >&2
    cat "$work/haproxy.log" >&2
    stats >&2
    exit 1
fi
curl -sf "http://127.0.0.1:$lb_port/readyz" >/dev/null

# Warm-up: each replica computes the load's /accuracy answers once (about 0.1 s each on the
# April distribution) so that the measured run sees steady state, not 16 connections queued
# behind cold-cache computations.
for i in $(seq 1 "$REPLICAS"); do
    for r in 0 1 2 3 4 5 6 7; do
        lat="$(awk -v r="$r" 'BEGIN { printf "%.4f", 42.24 + 0.01 * r }')"
        curl -sf -o /dev/null "http://${addrs[i]}/accuracy?lat=$lat&lon=-83.7430&time=2013-04-15T08:30:00-04:00"
    done
done

echo "replicas: ${addrs[*]}; balancer 127.0.0.1:$lb_port; distribution: $distribution" >&2
echo "load: ${DURATION} s, $CONNECTIONS connections, $THREADS wrk threads" \
    "(deploy/local-cluster.lua: /accuracy, /cmm/estimate, /accuracy/map, /healthz)" >&2

victim=2
wrk -t"$THREADS" -c"$CONNECTIONS" -d"${DURATION}s" --timeout 10s \
    -s deploy/local-cluster.lua "http://127.0.0.1:$lb_port" >"$work/wrk.out" 2>&1 &
wrk_pid=$!
pids+=("$wrk_pid")

half_ms=$((DURATION * 500))
sleep "$(awk -v ms="$half_ms" 'BEGIN { printf "%.3f", ms / 1000 }')"
rss_kb="$(awk '/^VmRSS:/ {print $2}' "/proc/${replica_pids[victim]}/status")"
killed_at="$(date +%s%N)"
kill -s "$KILL_SIGNAL" "${replica_pids[victim]}"
echo "t = $((DURATION / 2)) s: sent SIG$KILL_SIGNAL to replica$victim (${addrs[victim]})" >&2
detect_ms="not seen"
for _ in $(seq 1 200); do
    status="$(stat_field "replica$victim" status)"
    if [[ "$status" == DOWN* ]]; then
        detect_ms="$(( ($(date +%s%N) - killed_at) / 1000000 )) ms"
        break
    fi
    sleep 0.05
done
wait "$wrk_pid" || true
cat "$work/wrk.out" >&2

# deploy/local-cluster.lua's done() prints "result requests=... failed=... p50_ms=... ...".
result="$(grep '^result ' "$work/wrk.out" || true)"
if [ -z "$result" ]; then
    echo "wrk produced no result line" >&2
    exit 1
fi
value() { echo "$result" | tr ' ' '\n' | awk -F= -v k="$1" '$1 == k { print $2 }'; }
requests="$(value requests)"
failed="$(value failed)"
retries="$(stat_field BACKEND wretr)"
redispatches="$(stat_field BACKEND wredis)"

echo
echo "$REPLICAS replicas behind HAProxy $(haproxy -v | awk 'NR == 1 {print $3}'), $(nproc) CPUs;" \
    "SIG$KILL_SIGNAL to one replica at t = $((DURATION / 2)) s of ${DURATION} s"
printf '%-22s %s\n' "requests served" "$requests ($(value rps) req/s)"
printf '%-22s %s\n' "failed requests" "$failed (non-2xx $(value status) [status:count $(value codes)], connect $(value connect), read $(value read), write $(value write), timeout $(value timeout))"
printf '%-22s %s\n' "latency p50 / p99" "$(value p50_ms) ms / $(value p99_ms) ms (max $(value max_ms) ms)"
printf '%-22s %s\n' "HAProxy retries" "$retries (redispatched: $redispatches)"
printf '%-22s %s\n' "marked down after" "$detect_ms"
printf '%-22s %s\n' "replica RSS" "$((rss_kb / 1024)) MiB (replica$victim before the kill)"
for i in $(seq 1 "$REPLICAS"); do
    printf '%-22s %s\n' "  replica$i" "$(stat_field "replica$i" status), $(stat_field "replica$i" stot) sessions"
done
if [ "$failed" -ne 0 ]; then
    echo "FAIL: $failed requests failed" >&2
    exit 1
fi
if [ "$requests" -lt 100 ]; then
    echo "FAIL: only $requests requests served" >&2
    exit 1
fi
echo "PASS: no failed request"
