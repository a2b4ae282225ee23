#!/usr/bin/env bash
# A client generated from the served OpenAPI document, not curl: starts a
# real server, generates a Python client from its /openapi.json with
# openapi-python-client (pinned), runs the README's walkthrough through it
# (scripts/client_walkthrough.py: robot, session, measurements, estimate,
# replan, exports, the session read back), and validates the document with
# openapi-generator's own validator (pinned; needs Java, which CI installs
# when missing). A document a generator cannot use fails this script.
#
# Environment: RECAL_BIN (default target/debug/recal), CLIENT_VENV (default
# target/venv-client).
set -euo pipefail
cd "$(dirname "$0")/.."

OPC_VERSION=0.29.1
OAG_VERSION=7.26.0
VENV=${CLIENT_VENV:-target/venv-client}
if ! "$VENV/bin/openapi-python-client" --version 2>/dev/null | grep -q "$OPC_VERSION" \
   || ! "$VENV/bin/openapi-generator-cli" version 2>/dev/null | grep -q "$OAG_VERSION"; then
  echo "generated client: installing openapi-python-client $OPC_VERSION and openapi-generator-cli $OAG_VERSION into $VENV" >&2
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check \
    "openapi-python-client==$OPC_VERSION" "openapi-generator-cli==$OAG_VERSION"
fi

BIN=${RECAL_BIN:-target/debug/recal}
if [ ! -x "$BIN" ]; then
  cargo build --locked --quiet --bin recal
fi

TMP=$(mktemp -d)
TOKEN=$(python3 -c 'import secrets; print(secrets.token_hex(32))')
RECAL_ADMIN_TOKEN="$TOKEN" RECAL_LOG=warn "$BIN" serve --listen 127.0.0.1:0 \
  --database "$TMP/recal.db" >"$TMP/stdout" 2>"$TMP/server.log" &
PID=$!
cleanup() {
  kill "$PID" 2>/dev/null || true
  wait "$PID" 2>/dev/null || true
  rm -rf "$TMP"
}
trap cleanup EXIT
ADDR=
for _ in $(seq 1 300); do
  ADDR=$(sed -n 's/^listening on //p' "$TMP/stdout" | head -n1)
  [ -n "$ADDR" ] && break
  if ! kill -0 "$PID" 2>/dev/null; then
    echo "generated client: the server did not start:" >&2
    cat "$TMP/server.log" >&2
    exit 1
  fi
  sleep 0.1
done
[ -n "$ADDR" ] || { echo "generated client: the server did not print its address" >&2; exit 1; }
BASE="http://$ADDR"

curl -sf "$BASE/openapi.json" -o "$TMP/openapi.json"

# openapi-generator's validator, on the document as served (no flag turns
# validation off)
"$VENV/bin/openapi-generator-cli" validate -i "$TMP/openapi.json"

# the Python client, installed into the venv, and the walkthrough through it
(cd "$TMP" && "$OLDPWD/$VENV/bin/openapi-python-client" generate --path "$TMP/openapi.json" \
  --meta setup --output-path "$TMP/client" >"$TMP/generate.log" 2>&1) || {
  cat "$TMP/generate.log" >&2
  exit 1
}
if grep -q "Unable to parse\|Could not\|Cannot parse" "$TMP/generate.log"; then
  echo "generated client: the generator left parts of the document out:" >&2
  cat "$TMP/generate.log" >&2
  exit 1
fi
"$VENV/bin/pip" install --quiet --disable-pip-version-check --force-reinstall --no-deps "$TMP/client"
"$VENV/bin/pip" install --quiet --disable-pip-version-check httpx attrs python-dateutil
"$VENV/bin/python" scripts/client_walkthrough.py "$BASE" "$TOKEN" data/zebra_zero.json
