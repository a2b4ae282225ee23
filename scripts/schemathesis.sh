#!/usr/bin/env bash
# Schemathesis against a real recal server: every check at its default
# (positive-data acceptance expects only 2xx/401/403/404/409 for a
# schema-valid request), all phases (examples, coverage, fuzzing,
# stateful); exits non-zero on any failure. The server runs with an admin
# token on a temporary database, so the auth checks (ignored_auth) are
# exercised too. The only failures dropped are the documented data-dependent
# 422s, each listed by operation and reason in scripts/schemathesis_hooks.py.
#
#   scripts/schemathesis.sh                 # a fresh seed (printed)
#   CI=1 scripts/schemathesis.sh            # as CI runs it: a fixed seed
#   SCHEMATHESIS_EXAMPLES=100 scripts/schemathesis.sh   # a longer run
#
# Environment: RECAL_BIN (default: target/debug/recal, built if missing),
# SCHEMATHESIS_VENV (default: target/venv), SCHEMATHESIS_EXAMPLES (default
# 50 per operation), SCHEMATHESIS_SEED (default: 20261215 with CI set, else
# a fresh one), SCHEMATHESIS_MAX_TIME (seconds, default: none),
# SCHEMATHESIS_REPORT_DIR (the HAR file of every request and answer is kept
# there).
#
# Two runs on one server: the stateful phase alone over a session's
# calibration operations (the walk, on the fresh database), then every
# operation in every phase. Besides Schemathesis' own verdicts, the script
# fails when the stateful phases did not walk a whole session: no 2xx
# answer to POST measurements, estimate or replan in the two HAR reports
# (the table of 2xx answers per session operation is printed).
set -euo pipefail
cd "$(dirname "$0")/.."

ST_VERSION=4.32.5
VENV=${SCHEMATHESIS_VENV:-target/venv}
if ! "$VENV/bin/schemathesis" --version 2>/dev/null | grep -q "version $ST_VERSION"; then
  echo "schemathesis: installing schemathesis $ST_VERSION into $VENV" >&2
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet --disable-pip-version-check "schemathesis==$ST_VERSION"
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
    echo "schemathesis: the server did not start:" >&2
    cat "$TMP/server.log" >&2
    exit 1
  fi
  sleep 0.1
done
if [ -z "$ADDR" ]; then
  echo "schemathesis: the server did not print its address" >&2
  exit 1
fi
BASE="http://$ADDR"

# Every request and answer goes to a HAR report (kept when
# SCHEMATHESIS_REPORT_DIR is set): the walk check below reads it.
REPORT_DIR=${SCHEMATHESIS_REPORT_DIR:-$TMP/report}
mkdir -p "$REPORT_DIR"
extra=(--report har --report-dir "$REPORT_DIR")
if [ -n "${SCHEMATHESIS_MAX_TIME:-}" ]; then
  extra+=(--max-time "$SCHEMATHESIS_MAX_TIME")
fi
if [ -n "${SCHEMATHESIS_SEED:-}" ]; then
  SEED=$SCHEMATHESIS_SEED
elif [ -n "${CI:-}" ]; then
  SEED=20261215
else
  SEED=$(python3 -c 'import secrets; print(secrets.randbelow(2**31))')
fi
echo "schemathesis: seed $SEED (SCHEMATHESIS_SEED=$SEED repeats this run)" >&2
status=0
st() {
  PYTHONPATH="$PWD/scripts${PYTHONPATH:+:$PYTHONPATH}" SCHEMATHESIS_HOOKS=schemathesis_hooks \
  "$VENV/bin/schemathesis" --config-file scripts/schemathesis.toml run "$BASE/openapi.json" \
    --checks all --seed "$SEED" --header "Authorization: Bearer $TOKEN" \
    --request-timeout 60 --output-sanitize true "$@"
}
# First the walk: the stateful phase alone, over the operations of a
# session's calibration only (the robot list, sessions, measurements,
# estimate, replan, the session), on the fresh server. With every
# operation in play a walk of four links competes with the links of 27
# operations, and the state the earlier phases left (robots, cells,
# sessions made by the fuzzer, in an order two workers make at random)
# changes what the links offer, so how many walks got through to a replan
# varied from run to run with the same seed (7 to 27 in CI's runs of 24-25
# Dec, and none in a clean-clone run of 25 Dec). Here it starts from the
# same empty database every time: three runs of seed 20261215 here on 25
# Dec made the same walks (64 estimates and 53 replans answered 200 in
# each); CI's run of the same day, on its build, generated 1567 cases
# against these 1547, and the two runs together got 61 replans.
st --phases stateful --workers 1 \
  --include-name 'GET /v1/robots' --include-name 'POST /v1/sessions' \
  --include-name 'GET /v1/sessions/{id}' \
  --include-name 'POST /v1/sessions/{id}/measurements' \
  --include-name 'POST /v1/sessions/{id}/estimate' \
  --include-name 'POST /v1/sessions/{id}/replan' \
  "${extra[@]}" || status=$?
# Then everything: every operation, all phases.
st \
  --phases examples,coverage,fuzzing,stateful \
  --max-examples "${SCHEMATHESIS_EXAMPLES:-50}" \
  --workers 2 \
  "${extra[@]}" || status=$?
if ! kill -0 "$PID" 2>/dev/null; then
  echo "schemathesis: the server died during the run:" >&2
  tail -n 50 "$TMP/server.log" >&2
  exit 1
fi
# The stateful phase must have walked whole sessions: 2xx answers to
# measurements, estimate and replan. Only it can get them (the other phases
# call these operations on ids that do not exist), so they are counted over
# the whole report.
HARS=$(ls -t "$REPORT_DIR"/*.json 2>/dev/null | head -n2)
if [ "$(echo "$HARS" | grep -c .)" -lt 2 ]; then
  echo "schemathesis: expected the two runs' HAR reports in $REPORT_DIR" >&2
  status=1
elif ! python3 - $HARS <<'PY'
import collections, json, re, sys
entries = [e for f in sys.argv[1:] for e in json.load(open(f))["log"]["entries"]]
count = collections.Counter()
for e in entries:
    path = re.sub(r"^https?://[^/]+", "", e["request"]["url"]).split("?")[0]
    path = re.sub(r"^/v1/sessions/[^/]+", "/v1/sessions/{id}", path)
    path = re.sub(r"/(estimates|replans)/[^/]+", r"/\1/{x}", path)
    count[(e["request"]["method"], path, e["response"]["status"] // 100 == 2)] += 1
print("schemathesis: 2xx answers / calls per session operation (HAR report):")
for op in sorted({(m, p) for m, p, _ in count if p.startswith("/v1/sessions") and m in ("GET", "POST")}):
    ok, total = count[(*op, True)], count[(*op, True)] + count[(*op, False)]
    print(f"  {op[0]:6} {op[1]:45} {ok:5} / {total}")
walk = ["/v1/sessions/{id}/measurements", "/v1/sessions/{id}/estimate", "/v1/sessions/{id}/replan"]
missing = [p for p in walk if count[("POST", p, True)] == 0]
if missing:
    print("schemathesis: the stateful phase never got a 2xx from POST " + ", ".join(missing), file=sys.stderr)
    sys.exit(1)
PY
then
  status=1
fi
if grep -q "internal error" "$TMP/server.log"; then
  echo "schemathesis: the server logged internal errors:" >&2
  grep "internal error" "$TMP/server.log" | head -n 20 >&2
  status=1
fi
exit "$status"
