//! Liveness and readiness probes.

use axum::extract::State;
use axum::http::StatusCode;
use axum::routing::get;
use axum::{Json, Router};
use serde::Serialize;
use utoipa::ToSchema;

use super::error::{ApiError, ErrorBody};
use super::pool::PoolSnapshot;
use super::state::AppState;
use super::stats::CounterSnapshot;

/// The routes of this module.
pub fn routes() -> Router<AppState> {
    Router::new()
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/stats", get(stats))
}

/// Body of `/healthz`.
#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    /// Always `ok`.
    pub status: &'static str,
}

/// Body of `/readyz` when ready.
#[derive(Debug, Serialize, ToSchema)]
pub struct Readiness {
    /// Always `ready`.
    pub status: &'static str,
    /// Compute jobs that may still be admitted right now (0 means new work gets 503).
    pub pool_available: usize,
}

/// Liveness: 200 whenever the process is serving HTTP.
#[utoipa::path(get, path = "/healthz", tag = "ops",
    responses((status = 200, description = "The process is up", body = Health)))]
pub async fn healthz() -> Json<Health> {
    Json(Health { status: "ok" })
}

/// Readiness: 200 when new work can be served. 503 with `not_ready` when no traffic
/// distribution is loaded, `shutting_down` once a shutdown signal arrived, and `saturated`
/// when every pool thread has run one job for longer than the stuck threshold
/// (`--stuck-job-ms`, default request timeout + 5 s): new work could only queue behind work
/// that does not stop.
#[utoipa::path(get, path = "/readyz", tag = "ops",
    responses(
        (status = 200, description = "Ready to serve every endpoint", body = Readiness),
        (status = 503, description = "`not_ready` (no traffic distribution), `shutting_down` (draining after SIGTERM), `saturated` (every pool thread is held by stuck work)", body = ErrorBody),
    ))]
pub async fn readyz(State(state): State<AppState>) -> Result<Json<Readiness>, ApiError> {
    let unavailable =
        |code, message: String| ApiError::new(StatusCode::SERVICE_UNAVAILABLE, code, message);
    if state.traffic.is_none() {
        return Err(unavailable(
            "not_ready",
            "the traffic distribution is not loaded yet".into(),
        ));
    }
    if state.shutdown.is_draining() {
        return Err(ApiError::shutting_down());
    }
    let pool = state.pool.snapshot(state.stuck_after);
    if pool.stuck >= pool.threads {
        return Err(unavailable(
            "saturated",
            format!(
                "all {} pool threads have run one job for over {} ms (stuck work); \
                 {} more jobs are queued",
                pool.threads,
                state.stuck_after.as_millis(),
                pool.queued
            ),
        ));
    }
    Ok(Json(Readiness {
        status: "ready",
        pool_available: pool.available,
    }))
}

/// Body of `/stats`.
#[derive(Debug, Serialize, ToSchema)]
pub struct Stats {
    pub pool: PoolSnapshot,
    /// A running job older than this counts as stuck, milliseconds.
    pub stuck_after_ms: u64,
    /// Counters since start-up.
    pub counters: CounterSnapshot,
}

/// Pool occupancy and the service's counters (shed, timed-out, refused and cut requests,
/// connections). The same numbers a metrics exporter would publish.
#[utoipa::path(get, path = "/stats", tag = "ops",
    responses((status = 200, description = "Pool occupancy and counters", body = Stats)))]
pub async fn stats(State(state): State<AppState>) -> Json<Stats> {
    Json(Stats {
        pool: state.pool.snapshot(state.stuck_after),
        stuck_after_ms: u64::try_from(state.stuck_after.as_millis()).unwrap_or(u64::MAX),
        counters: state.counters.snapshot(),
    })
}
