#!/usr/bin/env bash
# Schemathesis (from PyPI) against the committed OpenAPI document (api/openapi.json) and the live
# server: installs it in a venv under target/, builds the release binary, starts `shoal serve` on
# a free local port, runs every check (no 5xx, status codes, content types, headers and bodies
# conform to the document, schema-invalid requests refused, schema-valid ones accepted; settings
# in .ci/schemathesis.toml) over the examples, coverage, fuzzing and stateful phases, stops the
# server. The WebSocket routes /api/v1/sessions/{id}/stream and .../control are left out:
# Schemathesis speaks HTTP only (tests/service.rs drives the stream, tests/external_service.rs
# the controller's socket).
#
# Reports (JSON, HAR) and the log: target/schemathesis/. Last line: `N passed, M failed` (test
# cases). Exits non-zero on any failure, error, 5xx or server panic.
# Environment: SHOAL_SCHEMATHESIS_EXAMPLES (test cases per operation and phase, default 300),
# SHOAL_SCHEMATHESIS_SEED (default 1; `random` for a fresh one), SHOAL_SCHEMATHESIS_PORT.
set -euo pipefail
cd "$(dirname "$0")/.."

SCHEMATHESIS_VERSION="4.32.5"
VENV="target/schemathesis-venv"
OUT="target/schemathesis"
EXAMPLES="${SHOAL_SCHEMATHESIS_EXAMPLES:-300}"
SEED="${SHOAL_SCHEMATHESIS_SEED:-1}"

fail() { echo "schemathesis: $*" >&2; echo "0 passed, 1 failed"; exit 1; }

echo "== schemathesis $SCHEMATHESIS_VERSION (venv $VENV)"
if ! "$VENV/bin/schemathesis" --version 2>/dev/null | grep -qF "version $SCHEMATHESIS_VERSION"; then
  rm -rf "$VENV"
  python3 -m venv "$VENV" || fail "python3 -m venv failed"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check "schemathesis==$SCHEMATHESIS_VERSION" \
    || fail "pip install schemathesis==$SCHEMATHESIS_VERSION failed"
fi
"$VENV/bin/schemathesis" --version

# .ci/run sets SHOAL_PREBUILT to the binary the tests built (target/ci/shoal): building another
# with `cargo build` (another feature set: no dev-dependencies) would take minutes for nothing.
if [ -n "${SHOAL_PREBUILT:-}" ] && [ -x "$SHOAL_PREBUILT" ]; then
  BIN="$SHOAL_PREBUILT"
else
  echo "== cargo build --release --bin shoal"
  cargo build --release --bin shoal || fail "build failed"
  BIN="${CARGO_TARGET_DIR:-target}/release/shoal"
fi

PORT="${SHOAL_SCHEMATHESIS_PORT:-$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}"
rm -rf "$OUT"
mkdir -p "$OUT"
LOG="$OUT/server.log"
# Over a fresh SQLite store, as deployed (the store is part of what is tested).
DATA="$(mktemp -d)"
"$BIN" serve --bind "127.0.0.1:$PORT" --workers 1 --data-dir "$DATA" >"$LOG" 2>&1 &
SERVER=$!
stop_server() {
  if kill -0 "$SERVER" 2>/dev/null; then
    kill -TERM "$SERVER" 2>/dev/null || true
    wait "$SERVER" 2>/dev/null || true
  fi
}
trap stop_server EXIT

for _ in $(seq 1 100); do
  if curl -fsS "http://127.0.0.1:$PORT/readyz" >/dev/null 2>&1; then break; fi
  kill -0 "$SERVER" 2>/dev/null || { cat "$LOG" >&2; fail "the server exited"; }
  sleep 0.1
done
curl -fsS "http://127.0.0.1:$PORT/readyz" >/dev/null || { cat "$LOG" >&2; fail "the server never became ready"; }

echo "== schemathesis run api/openapi.json --url http://127.0.0.1:$PORT (checks: all, $EXAMPLES examples, seed $SEED)"
SEED_ARGS=(--seed "$SEED")
[ "$SEED" = "random" ] && SEED_ARGS=()
set +e
# Run from $OUT so that Hypothesis's own files land there, not in the work tree.
(cd "$OUT" && timeout 300 "../../$VENV/bin/schemathesis" --config-file ../../.ci/schemathesis.toml \
  run ../../api/openapi.json \
  --url "http://127.0.0.1:$PORT" \
  --exclude-path '/api/v1/sessions/{id}/stream' \
  --exclude-path '/api/v1/sessions/{id}/control' \
  --checks all \
  --max-examples "$EXAMPLES" \
  "${SEED_ARGS[@]}" \
  --workers 1 \
  --request-timeout 30 \
  --no-color \
  --report json,har --report-dir .) 2>&1 | tee "$OUT/schemathesis.log"
RC=${PIPESTATUS[0]}
set -e
SERVER_ALIVE=1
kill -0 "$SERVER" 2>/dev/null || SERVER_ALIVE=0
stop_server
trap - EXIT

# The figures, from the JSON report (test cases, failures) and the HAR file (requests, statuses).
FIGURES="$(cd "$OUT" && python3 - <<'EOF'
import glob, json, collections
reports = glob.glob("json-*.json")
hars = glob.glob("har-*.json")
if not reports or not hars:
    print("none")
    raise SystemExit
run = json.load(open(reports[0]))
entries = json.load(open(hars[0]))["log"]["entries"]
statuses = collections.Counter(e["response"]["status"] for e in entries)
cases = run["test_cases"]
bad = cases["with_failures"] + cases["errored"]
print(run["schemathesis_version"], cases["generated"], len(entries),
      sum(n for s, n in statuses.items() if s >= 500), cases["unique_failures"], cases["errored"],
      cases["generated"] - bad, bad,
      " ".join(f"{s}:{n}" for s, n in sorted(statuses.items())))
EOF
)"
[ "$FIGURES" != "none" ] || { tail -n 30 "$LOG" >&2; fail "no report (schemathesis exit code $RC)"; }
read -r VERSION CASES REQUESTS SERVER_ERRORS FAILURES ERRORS PASSED FAILED STATUSES <<<"$FIGURES"
PANICS="$(grep -c 'panicked' "$LOG" || true)"

echo "schemathesis $VERSION: $CASES test cases, $REQUESTS requests (status:count $STATUSES), $FAILURES failures, $ERRORS errors, $SERVER_ERRORS responses 5xx, $PANICS server panics"
STATUS=0
if [ "$RC" -ne 0 ] || [ "$FAILURES" -ne 0 ] || [ "$ERRORS" -ne 0 ] || [ "$SERVER_ERRORS" -ne 0 ] \
  || [ "$PANICS" -ne 0 ] || [ "$SERVER_ALIVE" -ne 1 ]; then
  echo "--- server log (tail)" >&2
  tail -n 30 "$LOG" >&2
  [ "$SERVER_ALIVE" -eq 1 ] || echo "schemathesis: the server died during the run" >&2
  STATUS=1
  [ "$FAILED" -gt 0 ] || FAILED=1
fi
echo "$PASSED passed, $FAILED failed"
exit "$STATUS"
