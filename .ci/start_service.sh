# Sourced by .ci/schemathesis.sh and benches/slow_clients.sh.
# start_service BINARY [serve options...]: starts `BINARY serve` on a free loopback port with
# JSON logs, waits for it to listen, sets $server (its pid) and $addr (host:port), and stops it
# on exit.
start_service() {
    local binary=$1
    shift
    service_log=$(mktemp)
    RUST_LOG="${RUST_LOG:-warn,cmm_accuracy=info}" "$binary" serve --addr 127.0.0.1:0 \
        --log-format json "$@" >"$service_log" 2>&1 &
    server=$!
    trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; rm -f "$service_log"' EXIT
    addr=""
    for _ in $(seq 1 100); do
        addr=$(python3 .ci/listen_addr.py "$service_log")
        [[ -n "$addr" ]] && return 0
        sleep 0.1
    done
    echo "the service did not start:" >&2
    cat "$service_log" >&2
    exit 1
}
