# Shoal: one static binary on a distroless base (no shell, no package manager, non-root).
# Build from the repository root:  docker build -t shoal:0.1.0 .
# See deploy/README.md for running it (compose, Kubernetes) and every environment variable.

# ---- builder: a static musl binary, so the runtime image needs no libc at all.
FROM rust:1.95-bookworm AS builder

# musl-gcc compiles the C inside the crate (bundled SQLite, zstd) for the musl target.
# DL3008 (pin apt versions) is waived: musl-tools comes from the base image's Debian release,
# and a pinned version would break the build when bookworm's archive moves on.
# hadolint ignore=DL3008
RUN apt-get update \
 && apt-get install -y --no-install-recommends musl-tools \
 && rm -rf /var/lib/apt/lists/* \
 && rustup target add x86_64-unknown-linux-musl

WORKDIR /src
# .dockerignore keeps the context to what the build reads (manifest, lock file, src/, web/,
# benches/ because Cargo.toml names them); the dashboard in web/ is embedded in the binary.
COPY . .

# Line-table debug info (Cargo.toml's release profile) is kept for readable backtraces; the
# DWARF beyond that is stripped to keep the image small. The cache mounts only speed up
# rebuilds (BuildKit); the binary is copied out of the cached target dir.
ENV CARGO_PROFILE_RELEASE_STRIP=debuginfo
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked --bin shoal --target x86_64-unknown-linux-musl \
 && cp target/x86_64-unknown-linux-musl/release/shoal /usr/local/bin/shoal

# distroless has no shell to mkdir with: the data dir is made here and copied with its owner.
RUN mkdir -p /rootfs/var/lib/shoal

# ---- runtime
FROM gcr.io/distroless/static-debian12:nonroot

# No source or licenses label: the repository names neither a public URL nor a licence yet.
ARG VERSION=0.1.0
LABEL org.opencontainers.image.title="shoal" \
      org.opencontainers.image.description="Formation-control simulation service for underactuated AUVs (REST + WebSocket, web dashboard)" \
      org.opencontainers.image.version="${VERSION}" \
      org.opencontainers.image.base.name="gcr.io/distroless/static-debian12:nonroot"

COPY --from=builder /usr/local/bin/shoal /usr/local/bin/shoal
COPY --from=builder --chown=65532:65532 /rootfs/var/lib/shoal /var/lib/shoal

# Numeric, so that Kubernetes' runAsNonRoot can verify it (65532 = distroless `nonroot`).
USER 65532:65532

# Listen on every interface inside the container (the binary's default is loopback only).
ENV SHOAL_BIND=0.0.0.0:8080 \
    SHOAL_DATA_DIR=/var/lib/shoal
EXPOSE 8080
# The SQLite store of role `all`; declared after the COPY so a new volume starts owned by 65532.
VOLUME ["/var/lib/shoal"]

# No curl in distroless: the binary probes itself (GET /readyz on the SHOAL_BIND port).
HEALTHCHECK --interval=15s --timeout=3s --start-period=10s --retries=3 \
  CMD ["/usr/local/bin/shoal", "healthcheck"]

ENTRYPOINT ["/usr/local/bin/shoal"]
CMD ["serve"]
