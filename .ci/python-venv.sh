# Sourced by .ci/test: a Python venv under target/ with the `websockets` package (the only
# non-standard package the examples in examples/ use), first on PATH so that the tests'
# `python3` is the venv's. Reused when it is already there.
WEBSOCKETS_VERSION="17.4"
PY_VENV="${CARGO_TARGET_DIR:-$PWD/target}/py-venv"
if ! "$PY_VENV/bin/python3" -c "import websockets" 2>/dev/null; then
  echo "== python venv with websockets==$WEBSOCKETS_VERSION in $PY_VENV"
  python3 -m venv "$PY_VENV"
  "$PY_VENV/bin/pip" install --quiet --disable-pip-version-check "websockets==$WEBSOCKETS_VERSION"
fi
export PATH="$PY_VENV/bin:$PATH"
