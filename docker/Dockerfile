# Multi-stage build of the cmm-accuracy binary (see README.md, "Docker").
#   docker build -f docker/Dockerfile -t cmm-accuracy .
#   docker run --rm -p 8080:8080 cmm-accuracy
FROM rust:1.95 AS builder
WORKDIR /src
COPY Cargo.toml Cargo.lock ./
COPY src ./src
COPY benches ./benches
RUN cargo build --release --locked --bin cmm-accuracy

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 cmm
COPY --from=builder /src/target/release/cmm-accuracy /usr/local/bin/cmm-accuracy
USER cmm
EXPOSE 8080
ENV CMM_LOG_FORMAT=json
ENTRYPOINT ["cmm-accuracy"]
CMD ["serve", "--addr", "0.0.0.0:8080"]
