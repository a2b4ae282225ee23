#!/usr/bin/env bash
# A throwaway PostgreSQL cluster for tests and benchmarks.
#
#   scripts/pg.sh start DIR [PORT]   initdb (if DIR has no cluster) and start it;
#                                    prints the URL of its `postgres` database
#   scripts/pg.sh stop DIR           stop it (fast shutdown)
#   scripts/pg.sh version DIR        print the server's version
#   scripts/pg.sh ctl DIR            print the pg_ctl command line for DIR
#                                    (what tests/pg_outage.rs runs with
#                                    `stop`/`start` appended)
#
# The binaries (initdb, pg_ctl, postgres) are taken from PATH, else from
# Debian's /usr/lib/postgresql/*/bin. PostgreSQL refuses to run as root:
# as root the cluster is made and run by the unprivileged user
# RECAL_PG_USER (default `nobody`), which must be able to write DIR's
# parent. The cluster listens on 127.0.0.1:PORT (default: the first free
# port from 54320) and on a socket in DIR; user `recal`, trust
# authentication (it is reachable from this machine only). Settings are
# the server's defaults (fsync on, synchronous_commit on) except
# max_connections = 400, for the many servers the tests start.
set -euo pipefail

die() { echo "pg.sh: $*" >&2; exit 1; }

find_bin() {
  local b
  if b=$(command -v "$1" 2>/dev/null); then echo "$b"; return; fi
  for d in /usr/lib/postgresql/*/bin; do
    if [ -x "$d/$1" ]; then echo "$d/$1"; return; fi
  done
  return 1
}

as_owner() {
  if [ "$(id -u)" -eq 0 ]; then
    local user="${RECAL_PG_USER:-nobody}"
    if command -v runuser >/dev/null 2>&1; then
      runuser -u "$user" -- "$@"
    else
      su -s /bin/sh "$user" -c "$(printf '%q ' "$@")"
    fi
  else
    "$@"
  fi
}

port_free() {
  ! (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null
}

cmd="${1:-}"; dir="${2:-}"
[ -n "$cmd" ] && [ -n "$dir" ] || die "usage: pg.sh start|stop|ctl DIR [PORT]"
PG_CTL=$(find_bin pg_ctl) || die "pg_ctl not found (install Debian's postgresql package)"
INITDB=$(find_bin initdb) || die "initdb not found (install Debian's postgresql package)"

case "$cmd" in
  start)
    mkdir -p "$dir"
    if [ "$(id -u)" -eq 0 ]; then chown "${RECAL_PG_USER:-nobody}" "$dir"; fi
    chmod 700 "$dir"
    if [ ! -f "$dir/data/PG_VERSION" ]; then
      port="${3:-}"
      if [ -z "$port" ]; then
        for p in $(seq 54320 54399); do
          if port_free "$p"; then port=$p; break; fi
        done
      fi
      [ -n "$port" ] || die "no free port in 54320-54399"
      as_owner "$INITDB" -D "$dir/data" -U recal --auth=trust -E UTF8 --locale=C.UTF-8 >"$dir/initdb.log" 2>&1 \
        || { cat "$dir/initdb.log" >&2; die "initdb failed"; }
      as_owner sh -c "cat >> '$dir/data/postgresql.conf'" <<EOF
# scripts/pg.sh
listen_addresses = '127.0.0.1'
port = $port
unix_socket_directories = '$dir'
max_connections = 400
EOF
    fi
    port=$(sed -n 's/^port = \([0-9]*\)$/\1/p' "$dir/data/postgresql.conf" | tail -1)
    as_owner "$PG_CTL" -D "$dir/data" -l "$dir/server.log" -w -t 60 start >/dev/null \
      || { tail -20 "$dir/server.log" >&2; die "the server did not start"; }
    echo "postgres://recal@127.0.0.1:$port/postgres"
    ;;
  stop)
    if [ -f "$dir/data/postmaster.pid" ]; then
      as_owner "$PG_CTL" -D "$dir/data" -m fast -w -t 60 stop >/dev/null
    fi
    ;;
  version)
    "$(dirname "$PG_CTL")/postgres" --version
    ;;
  ctl)
    if [ "$(id -u)" -eq 0 ]; then
      if command -v runuser >/dev/null 2>&1; then
        printf 'runuser -u %s -- ' "${RECAL_PG_USER:-nobody}"
      else
        die "as root, ctl needs runuser"
      fi
    fi
    echo "$PG_CTL -D $dir/data -l $dir/server.log -w -t 60"
    ;;
  *) die "unknown command $cmd" ;;
esac
