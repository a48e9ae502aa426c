#!/usr/bin/env bash
# A bounded schemathesis run (all checks, about 2 minutes) against the release service
# (the build `cargo test --release` already made). Installs the pinned schemathesis into target/ and starts and stops the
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

cargo build --release --quiet --bin cmm-accuracy
# A small admission budget keeps every admitted request well inside the request timeout on
# a loaded CI machine (larger ones get 422 too_expensive, which the schema documents).
source .ci/start_service.sh
start_service ./target/release/cmm-accuracy --accuracy-max-cost 10000000 --request-timeout-ms 120000
echo "schemathesis ${SCHEMATHESIS_VERSION} against http://${addr} for ${SECONDS_BUDGET} s"
# pipefail: the run fails when schemathesis does; only its summary is printed.
"$venv/bin/st" --no-color --config-file .ci/schemathesis.toml run "http://${addr}/openapi.json" \
    --checks all --max-time "$SECONDS_BUDGET" --workers 1 --request-timeout 120 \
    --max-response-time 100 --seed 1 \
    2>&1 | tail -"${SCHEMATHESIS_TAIL:-60}"
