#!/usr/bin/env bash
# Slow and idle clients (README, "Reliability"): builds the release binary, starts it on a
# free loopback port with its defaults, then runs benches/slow_clients.py with 2 000 slowloris
# connections and with 20 000 silent ones (2 client processes: each has its own open-file
# limit), and prints the normal client's latency and the server's RSS and descriptors.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet --bin cmm-accuracy
log=$(mktemp)
RUST_LOG=warn,cmm_accuracy=info ./target/release/cmm-accuracy serve --addr 127.0.0.1:0 \
    --log-format json >"$log" 2>&1 &
server=$!
trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; rm -f "$log"' EXIT
addr=""
for _ in $(seq 1 100); do
    addr=$(python3 .ci/listen_addr.py "$log")
    [[ -n "$addr" ]] && break
    sleep 0.1
done
port=${addr##*:}
echo "server pid $server on 127.0.0.1:$port"
python3 benches/slow_clients.py "127.0.0.1:$port" "$server" 2000 slow 1 15
python3 benches/slow_clients.py "127.0.0.1:$port" "$server" 20000 silent 2 15
