# Multi-stage build of the cmm-accuracy binary (see README.md, "Replicas behind a load
# balancer"). Build from the repository root:
#   docker build -f deploy/Dockerfile -t cmm-accuracy .
#   docker run --rm -p 8080:8080 cmm-accuracy
# deploy/compose.yaml and deploy/k8s/ run this image.
FROM rust:1.95 AS builder
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY src ./src
# Cargo.toml names the bench targets, so their sources must exist for the manifest to load.
COPY benches ./benches
RUN cargo build --release --locked --bin cmm-accuracy

FROM debian:bookworm-slim
# curl: the compose health check (GET /readyz) runs inside the container.
RUN apt-get update \
    && apt-get install -y --no-install-recommends curl ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 cmm
COPY --from=builder /src/target/release/cmm-accuracy /usr/local/bin/cmm-accuracy
USER 10001
EXPOSE 8080
ENV CMM_ADDR=0.0.0.0:8080 \
    CMM_LOG_FORMAT=json
ENTRYPOINT ["cmm-accuracy"]
CMD ["serve"]
