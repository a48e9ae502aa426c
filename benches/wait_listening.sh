# Sourced by benches/load.sh and deploy/local-cluster.sh.
# wait_listening LOG: prints the address of `cmm-accuracy serve --log-format json` from its
# "listening" log line, waiting up to 10 s; prints nothing if it never appears.
wait_listening() {
    local addr=""
    for _ in $(seq 1 100); do
        addr="$(grep -m1 '"message":"listening"' "$1" | sed -E 's/.*"addr":"([^"]+)".*/\1/' || true)"
        [ -n "$addr" ] && break
        sleep 0.1
    done
    echo "$addr"
}
