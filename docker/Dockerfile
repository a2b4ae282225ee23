# recal: multi-stage build, non-root runtime, database on a volume.
# Build from the repository root:  docker build -f docker/Dockerfile -t recal .
FROM rust:1-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY src ./src
COPY migrations ./migrations
COPY data ./data
COPY benches ./benches
RUN cargo build --release --locked --bin recal

FROM debian:bookworm-slim
RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates curl \
 && rm -rf /var/lib/apt/lists/* \
 && useradd --system --uid 10001 --home-dir /var/lib/recal --create-home recal
COPY --from=build /src/target/release/recal /usr/local/bin/recal
USER recal
VOLUME ["/var/lib/recal"]
ENV RECAL_DATABASE=/var/lib/recal/recal.db \
    RECAL_LISTEN=0.0.0.0:8080
EXPOSE 8080
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s \
  CMD curl -fsS http://127.0.0.1:8080/health || exit 1
STOPSIGNAL SIGTERM
ENTRYPOINT ["recal"]
CMD ["serve", "--listen", "0.0.0.0:8080"]
