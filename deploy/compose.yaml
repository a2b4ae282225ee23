# recal as a fleet: three stateless instances on one PostgreSQL database,
# behind nginx. From the repository root:
#
#   openssl rand -hex 32 > deploy/admin-token                 # the admin token (API.md "Cells and tokens")
#   openssl rand -hex 24 > deploy/db-password                 # PostgreSQL's password for user recal
#   printf 'db:5432:recal:recal:%s\n' "$(cat deploy/db-password)" > deploy/db-pgpass
#   chmod 644 deploy/admin-token deploy/db-pgpass             # read by the containers' users (not world-readable
#                                                             # on a shared host: chown them to uid 10001 instead)
#   docker compose -f deploy/compose.yaml up -d --build
#   curl -s localhost:8080/health                             # {"status":"ok",...,"database":"postgres"}
#
# (deploy/admin-token, db-password and db-pgpass are git-ignored.)
#
# Every instance is the same: same image, same admin token, same database.
# Any of them may answer any request (no sticky sessions): idempotency
# keys, token revocations, sessions and estimates live in PostgreSQL. The
# first instance to start migrates the database; the others wait for it.
# An instance that dies loses no acknowledged write; nginx sends the next
# requests to the others (a request in flight on it fails, and a client
# retries it with the same Idempotency-Key).
#
# PostgreSQL is the part to make durable and available: its volume, its
# backups (pg_dump or WAL archiving), a standby if one machine's outage must
# not stop the service. While it cannot be reached every instance answers
# 503 database_unavailable (Retry-After: 1) within RECAL_DATABASE_TIMEOUT
# and /health 503 with "database": "unreachable"; they serve again by
# themselves when it is back.
name: recal-fleet

x-recal: &recal
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: recal:latest
  environment:
    RECAL_LOG: info
    RECAL_LISTEN: 0.0.0.0:8080
    # No password in the URL: it comes from the pgpass secret.
    RECAL_DATABASE_URL: postgres://recal@db:5432/recal?sslmode=disable
    PGPASSFILE: /run/secrets/recal_db_pgpass
    RECAL_DATABASE_TIMEOUT: 2s
    # 3 instances x 16 connections, under PostgreSQL's max_connections
    # (100 by default).
    RECAL_DATABASE_POOL: "16"
    RECAL_ADMIN_TOKEN_FILE: /run/secrets/recal_admin_token
  secrets:
    - recal_admin_token
    - recal_db_pgpass
  depends_on:
    db:
      condition: service_healthy
  restart: unless-stopped
  stop_grace_period: 30s

services:
  db:
    image: postgres:16-bookworm
    environment:
      POSTGRES_USER: recal
      POSTGRES_DB: recal
      POSTGRES_PASSWORD_FILE: /run/secrets/recal_db_password
    secrets:
      - recal_db_password
    volumes:
      - recal-pg:/var/lib/postgresql/data
    # synchronous_commit stays on (the default): a batch is acknowledged
    # once PostgreSQL has it on disk.
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U recal -d recal"]
      interval: 2s
      timeout: 2s
      retries: 30
    restart: unless-stopped

  recal-1: *recal
  recal-2: *recal
  recal-3: *recal

  proxy:
    image: nginx:1.27-bookworm
    ports:
      - "8080:8080"
    volumes:
      - ./nginx.conf:/etc/nginx/nginx.conf:ro
    depends_on:
      - recal-1
      - recal-2
      - recal-3
    restart: unless-stopped

secrets:
  recal_admin_token:
    file: ./admin-token
  recal_db_password:
    file: ./db-password
  recal_db_pgpass:
    file: ./db-pgpass

volumes:
  recal-pg:
