#!/usr/bin/env bash
# Slow and idle clients (README, "Reliability"): builds the release binary, starts it on a
# free loopback port with its defaults, then runs benches/slow_clients.py with 2 000 slowloris
# connections and with 20 000 silent ones (2 client processes: each has its own open-file
# limit), and prints the normal client's latency and the server's RSS and descriptors.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet --bin cmm-accuracy
source .ci/start_service.sh
start_service ./target/release/cmm-accuracy
port=${addr##*:}
echo "server pid $server on 127.0.0.1:$port"
python3 benches/slow_clients.py "127.0.0.1:$port" "$server" 2000 slow 1 15
python3 benches/slow_clients.py "127.0.0.1:$port" "$server" 20000 silent 2 15
