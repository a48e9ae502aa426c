# Three replicas of the service behind HAProxy, sharing one read-only distribution file.
#
#   cargo run --release -- ingest --out deploy/distribution.ctd ../shared/data/spmd/bsmp1-trip-starts-2013-04.csv
#   docker compose -f deploy/compose.yaml up --build        # the balancer on http://127.0.0.1:8080
#   docker compose -f deploy/compose.yaml up --scale cmm=5  # more replicas, no HAProxy reload
#
# CMM_DISTRIBUTION (default ./distribution.ctd, beside this file) picks another file. Docker
# cannot run on the development machines; deploy/local-cluster.sh runs the same HAProxy
# policy (deploy/haproxy/common.cfg) against three local processes instead.
name: cmm-accuracy

services:
  cmm:
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    image: cmm-accuracy:latest
    deploy:
      replicas: 3
      resources:
        limits:
          cpus: "2"
          memory: 1g
        reservations:
          cpus: "0.5"
          memory: 256m
    environment:
      CMM_ADDR: 0.0.0.0:8080
      CMM_TRAFFIC: /data/distribution.ctd
      CMM_LOG_FORMAT: json
      CMM_SHUTDOWN_GRACE_MS: "10000"
    volumes:
      - type: bind
        source: ${CMM_DISTRIBUTION:-./distribution.ctd}
        target: /data/distribution.ctd
        read_only: true
    read_only: true
    stop_signal: SIGTERM
    stop_grace_period: 15s
    healthcheck:
      test: ["CMD", "curl", "-fsS", "-o", "/dev/null", "http://127.0.0.1:8080/readyz"]
      interval: 5s
      timeout: 2s
      retries: 3
      start_period: 10s
    restart: unless-stopped
    expose:
      - "8080"

  lb:
    image: haproxy:2.6
    command: ["haproxy", "-W", "-db", "-f", "/usr/local/etc/haproxy/common.cfg", "-f", "/usr/local/etc/haproxy/backend-compose.cfg"]
    environment:
      CMM_LB_BIND: :8080
      CMM_LB_SOCKET: /tmp/haproxy.sock
    volumes:
      - type: bind
        source: ./haproxy
        target: /usr/local/etc/haproxy
        read_only: true
    ports:
      - "127.0.0.1:8080:8080"
    depends_on:
      cmm:
        condition: service_healthy
    restart: unless-stopped
