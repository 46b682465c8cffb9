#!/usr/bin/env bash
# The services the cluster tests need, from Debian's packages, on loopback ports of our own:
# installs nats-server and postgresql if missing, starts a throwaway PostgreSQL cluster
# (trust auth on 127.0.0.1, data under target/ci-postgres) and prints the variables the tests
# read. Source it: `. .ci/services.sh`. The tests start their own nats-server processes.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

need=()
command -v nats-server >/dev/null 2>&1 || need+=(nats-server)
ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || need+=(postgresql)
if [ ${#need[@]} -gt 0 ]; then
  echo "== installing ${need[*]} (apt)"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >/dev/null
  apt-get install -y -qq "${need[@]}" >/dev/null
fi

PG_BIN="$(dirname "$(ls /usr/lib/postgresql/*/bin/initdb | sort -V | tail -1)")"
PG_PORT="${SHOAL_PG_PORT:-55432}"
PG_DIR="$PWD/target/ci-postgres"
run_pg() {
  # PostgreSQL refuses to run as root.
  if [ "$(id -u)" = 0 ]; then runuser -u postgres -- "$@"; else "$@"; fi
}
if ! "$PG_BIN/pg_isready" -q -h 127.0.0.1 -p "$PG_PORT"; then
  rm -rf "$PG_DIR"
  mkdir -p "$PG_DIR"
  [ "$(id -u)" = 0 ] && chown postgres "$PG_DIR"
  run_pg "$PG_BIN/initdb" -D "$PG_DIR/data" -U shoal --auth=trust -E UTF8 >/dev/null
  run_pg "$PG_BIN/pg_ctl" -D "$PG_DIR/data" -l "$PG_DIR/log" -w \
    -o "-h 127.0.0.1 -p $PG_PORT -k $PG_DIR -c fsync=off -c max_connections=400" start >/dev/null
fi
export SHOAL_TEST_DATABASE_URL="postgres://shoal@127.0.0.1:$PG_PORT/postgres"
export SHOAL_TEST_NATS_SERVER="$(command -v nats-server)"
echo "== postgres on 127.0.0.1:$PG_PORT; nats-server at $SHOAL_TEST_NATS_SERVER"
