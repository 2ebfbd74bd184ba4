# syntax=docker/dockerfile:1
# The TeslaCharge station image. From the repository root:
#   docker build -f docker/Dockerfile -t teslacharge .
#   docker run -p 127.0.0.1:8080:8080 -v teslacharge-data:/data teslacharge
# Written without a Docker engine at hand: it has never been built (README, "Docker").

# The dashboard needs no node here: its build, web/dist, is committed and build.rs
# embeds it in the binary (README, "The dashboard"), so `COPY . .` brings it along.

FROM rust:1-bookworm AS build
WORKDIR /src
# Nothing to install: tokio-serial's serialport is built without libudev (Cargo.lock has
# no libudev-sys), and SQLite is compiled in by sqlx.
COPY . .
# The caches keep the registry and the build between builds; the binary is copied out
# of the cached target/ in the same step, since the cache is not part of the image.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked --bin teslacharge \
    && install -D -m 0755 target/release/teslacharge /out/teslacharge

FROM debian:bookworm-slim
# curl for the HEALTHCHECK. ca-certificates: the service makes no TLS connection today;
# kept (a few hundred kB) so that one added later does not fail on a missing trust store.
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates curl \
    && rm -rf /var/lib/apt/lists/*
# Not root. In the dialout group so that a real FT-150's USB serial adapter, passed with
# `--device /dev/ttyUSB0` (group dialout on Debian and Ubuntu hosts), can be opened.
RUN useradd --system --uid 10001 --user-group --groups dialout \
        --home-dir /data --no-create-home --shell /usr/sbin/nologin teslacharge \
    && install -d -o teslacharge -g teslacharge -m 0750 /data
COPY --from=build /out/teslacharge /usr/local/bin/teslacharge
COPY docker/station.toml /etc/teslacharge/station.toml
USER teslacharge
# The database lives on the volume: station.toml says /data/teslacharge.db, and a
# configuration that does not say puts the default teslacharge.db in the working
# directory, which is /data too.
WORKDIR /data
VOLUME /data
EXPOSE 8080
# /healthz: the process is up (/readyz would also fail while a robot is unreachable,
# which is the station's state, not the container's). Assumes the default port 8080.
HEALTHCHECK --interval=30s --timeout=3s --start-period=10s --retries=3 \
    CMD curl -fsS http://127.0.0.1:8080/healthz || exit 1
# Exec form: the service is PID 1 and gets SIGTERM itself, on which it brings the arm to
# a safe stop before exiting. The command is separate so that `docker run IMAGE serve
# --sim ...` and compose can replace it.
ENTRYPOINT ["teslacharge"]
CMD ["serve", "--config", "/etc/teslacharge/station.toml"]
