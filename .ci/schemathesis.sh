#!/usr/bin/env bash
# A bounded schemathesis run (all checks, about 2 minutes) against the service built by
# `cargo test`. Installs the pinned schemathesis into target/ and starts and stops the
# service itself. Usage: .ci/schemathesis.sh [seconds]
set -euo pipefail
cd "$(dirname "$0")/.."

SCHEMATHESIS_VERSION=4.32.5
SECONDS_BUDGET="${1:-120}"
venv=target/schemathesis-venv
if [[ ! -x "$venv/bin/st" ]] || ! "$venv/bin/pip" show schemathesis 2>/dev/null | grep -q "^Version: ${SCHEMATHESIS_VERSION}$"; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install --quiet --disable-pip-version-check "schemathesis==${SCHEMATHESIS_VERSION}"
fi

cargo build --quiet --bin cmm-accuracy
log=$(mktemp)
# The debug build is ~10× slower than release: a small admission budget keeps every admitted
# request well inside the request timeout (larger ones get 422 too_expensive).
RUST_LOG=warn,cmm_accuracy=info ./target/debug/cmm-accuracy serve --addr 127.0.0.1:0 \
    --log-format json --accuracy-max-cost 10000000 --request-timeout-ms 120000 >"$log" 2>&1 &
server=$!
trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; rm -f "$log"' EXIT
addr=""
for _ in $(seq 1 100); do
    addr=$(python3 .ci/listen_addr.py "$log")
    [[ -n "$addr" ]] && break
    sleep 0.1
done
if [[ -z "$addr" ]]; then
    echo "the service did not start:" >&2
    cat "$log" >&2
    exit 1
fi
echo "schemathesis ${SCHEMATHESIS_VERSION} against http://${addr} for ${SECONDS_BUDGET} s"
# pipefail: the run fails when schemathesis does; only its summary is printed.
"$venv/bin/st" --no-color --config-file .ci/schemathesis.toml run "http://${addr}/openapi.json" \
    --checks all --max-time "$SECONDS_BUDGET" --workers 1 --request-timeout 120 \
    --max-response-time 100 --seed 1 \
    2>&1 | tail -"${SCHEMATHESIS_TAIL:-60}"
