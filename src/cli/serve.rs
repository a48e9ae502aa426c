//! `cmm-accuracy serve`: the HTTP service.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use super::CliError;
use crate::api::pool::ComputePool;
use crate::api::server::{effective_max_connections, open_files_limit, ServerConfig};
use crate::api::state::{AppState, Limits, DEFAULT_RETRY_AFTER_S};
use crate::traffic::cost::DEFAULT_MAX_COST;
use crate::traffic::predict::PredictLimits;
use crate::traffic::service::DEFAULT_CACHE_CAPACITY;
use crate::traffic::AccuracyService;

/// Format of the log lines written to stdout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable single lines.
    Text,
    /// One JSON object per line (for log collectors).
    Json,
}

/// Arguments of `cmm-accuracy serve`. Every option can also be set by the environment
/// variable shown in `--help`; a flag wins over the variable.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// Address to listen on (port 0 picks a free port; the chosen address is logged).
    #[arg(long, env = "CMM_ADDR", default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,
    /// Most vehicles accepted in one /cmm/estimate request (422 too_many_vehicles beyond).
    #[arg(long, env = "CMM_MAX_VEHICLES", default_value_t = Limits::default().max_vehicles)]
    pub max_vehicles: usize,
    /// Largest accepted request body, bytes (413 payload_too_large beyond).
    #[arg(long, env = "CMM_MAX_BODY_BYTES", default_value_t = Limits::default().max_body_bytes)]
    pub max_body_bytes: usize,
    /// Per-request time limit, milliseconds (503 request_timeout beyond).
    #[arg(long, env = "CMM_REQUEST_TIMEOUT_MS", default_value_t = Limits::default().request_timeout_ms)]
    pub request_timeout_ms: u64,
    /// Blocking threads that run computations [default: number of CPUs].
    #[arg(long, env = "CMM_POOL_THREADS")]
    pub pool_threads: Option<usize>,
    /// Computations admitted beyond --pool-threads to wait for a thread; further ones are
    /// shed at once with 503 overloaded and Retry-After.
    #[arg(long, env = "CMM_POOL_QUEUE", default_value_t = 64)]
    pub pool_queue: usize,
    /// Retry-After sent with 503 overloaded, seconds.
    #[arg(long, env = "CMM_RETRY_AFTER_S", default_value_t = DEFAULT_RETRY_AFTER_S)]
    pub retry_after_s: u64,
    /// Threads one computation may use inside its pool job (a prediction's draws, a map's
    /// cells, a simulation's samples; `POST /theory/expected-error` uses at most 4)
    /// [default: number of CPUs]. At most --pool-threads × --job-threads compute threads run.
    #[arg(long, env = "CMM_JOB_THREADS")]
    pub job_threads: Option<usize>,
    /// Async worker threads (I/O and routing) [default: number of CPUs].
    #[arg(long, env = "CMM_WORKER_THREADS")]
    pub worker_threads: Option<usize>,
    /// On SIGINT/SIGTERM, time allowed for requests in flight to finish, milliseconds; then
    /// they are answered 503 shutting_down, their work is cancelled and the process exits
    /// (within about 1 s more).
    #[arg(long, env = "CMM_SHUTDOWN_GRACE_MS", default_value_t = 10_000)]
    pub shutdown_grace_ms: u64,
    /// A connection must deliver a complete request head within this time (of its accept,
    /// or of the first byte of a later request), milliseconds; else it is closed.
    #[arg(long, env = "CMM_HEADER_READ_TIMEOUT_MS", default_value_t = ServerConfig::default().header_read_timeout.as_millis() as u64)]
    pub header_read_timeout_ms: u64,
    /// A kept-alive connection with no request in flight and nothing written for this long
    /// is closed, milliseconds.
    #[arg(long, env = "CMM_IDLE_TIMEOUT_MS", default_value_t = ServerConfig::default().idle_timeout.as_millis() as u64)]
    pub idle_timeout_ms: u64,
    /// Most open connections (lowered to the open-file limit minus 256). At the cap the
    /// oldest connection without a request in flight is closed to make room, or the new one
    /// gets 503 too_many_connections.
    #[arg(long, env = "CMM_MAX_CONNECTIONS", default_value_t = ServerConfig::default().max_connections)]
    pub max_connections: usize,
    /// A pool job running longer than this counts as stuck; /readyz answers 503 saturated
    /// when every pool thread runs one, milliseconds [default: request timeout + 5000].
    #[arg(long, env = "CMM_STUCK_JOB_MS")]
    pub stuck_job_ms: Option<u64>,
    /// Largest N of an `/accuracy` query (given as `n`, or derived and then capped).
    #[arg(long, env = "CMM_ACCURACY_MAX_N", default_value_t = PredictLimits::default().max_n)]
    pub accuracy_max_n: u64,
    /// Largest number of draws K of an `/accuracy` query.
    #[arg(long, env = "CMM_ACCURACY_MAX_K", default_value_t = PredictLimits::default().max_k)]
    pub accuracy_max_k: u64,
    /// Most queries in one `POST /accuracy` batch.
    #[arg(long, env = "CMM_ACCURACY_MAX_BATCH", default_value_t = PredictLimits::default().max_batch)]
    pub accuracy_max_batch: usize,
    /// Most cells in one `/accuracy/map`.
    #[arg(long, env = "CMM_ACCURACY_MAX_MAP_CELLS", default_value_t = PredictLimits::default().max_map_cells)]
    pub accuracy_max_map_cells: u64,
    /// Admission budget of one `/accuracy` request (query, batch or map), vehicle-draws:
    /// predictions × K × N (N bounded from the distribution); above it 422 too_expensive.
    #[arg(long, env = "CMM_ACCURACY_MAX_COST", default_value_t = DEFAULT_MAX_COST)]
    pub accuracy_max_cost: u64,
    /// Entries of the `/accuracy` result cache (CLOCK-Pro eviction: entries used again are
    /// kept, one-off ones go first).
    #[arg(long, env = "CMM_ACCURACY_CACHE_ENTRIES", default_value_t = DEFAULT_CACHE_CAPACITY)]
    pub accuracy_cache_entries: usize,
    /// Traffic distribution written by `cmm-accuracy ingest` [default: the embedded
    /// synthetic distribution]. A file that fails to load stops the server at start-up.
    #[arg(long, env = "CMM_TRAFFIC")]
    pub traffic: Option<PathBuf>,
    /// Log format; the level is set by RUST_LOG (default info: one line per request).
    #[arg(long, env = "CMM_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
}

fn default_threads() -> usize {
    crate::parallelism::available()
}

/// Installs the global tracing subscriber (stdout; RUST_LOG filter, default `info`). Text
/// lines are coloured only when stdout is a terminal, so a log file or a collector gets no
/// ANSI escape codes.
pub fn init_logging(format: LogFormat) {
    use std::io::IsTerminal;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::stdout().is_terminal())
        .with_target(false);
    // try_init: a second call (tests) keeps the first subscriber.
    let _ = match format {
        LogFormat::Text => builder.compact().try_init(),
        LogFormat::Json => builder
            .json()
            .flatten_event(true)
            .with_span_list(false)
            .with_current_span(true)
            .try_init(),
    };
}

/// Builds the state from the arguments: limits, pool and the traffic distribution.
pub fn build_state(args: &ServeArgs) -> Result<AppState, CliError> {
    let pool_threads = args.pool_threads.unwrap_or_else(default_threads);
    if pool_threads == 0 {
        return Err(CliError::Failed("--pool-threads must be at least 1".into()));
    }
    let job_threads = args.job_threads.unwrap_or_else(default_threads);
    if job_threads == 0 {
        return Err(CliError::Failed("--job-threads must be at least 1".into()));
    }
    let traffic = match &args.traffic {
        Some(path) => AccuracyService::load(path)?,
        None => AccuracyService::embedded_default()?,
    }
    .with_threads(job_threads)
    .with_limits(PredictLimits {
        max_n: args.accuracy_max_n,
        max_k: args.accuracy_max_k,
        max_batch: args.accuracy_max_batch,
        max_map_cells: args.accuracy_max_map_cells,
        max_cost: args.accuracy_max_cost,
    })
    .with_cache_capacity(args.accuracy_cache_entries.max(1));
    let pool = ComputePool::new(pool_threads + args.pool_queue, args.retry_after_s)
        .with_threads(pool_threads);
    let mut state = AppState::with_pool(
        Limits {
            max_vehicles: args.max_vehicles,
            max_body_bytes: args.max_body_bytes,
            request_timeout_ms: args.request_timeout_ms,
        },
        pool,
        Some(Arc::new(traffic)),
    );
    state.job_threads = job_threads;
    if let Some(ms) = args.stuck_job_ms {
        state.stuck_after = Duration::from_millis(ms);
    }
    Ok(state)
}

/// The connection limits and timeouts from the arguments.
pub fn server_config(args: &ServeArgs) -> ServerConfig {
    ServerConfig {
        header_read_timeout: Duration::from_millis(args.header_read_timeout_ms.max(1)),
        idle_timeout: Duration::from_millis(args.idle_timeout_ms.max(1)),
        max_connections: effective_max_connections(args.max_connections, open_files_limit()),
        shutdown_grace: Duration::from_millis(args.shutdown_grace_ms),
    }
}

/// How long the runtime waits for blocking threads at exit. Cancelled work stops within
/// milliseconds; work that never checks its token must not keep the process alive.
const RUNTIME_SHUTDOWN_TIMEOUT: Duration = Duration::from_millis(300);

/// Runs `cmm-accuracy serve` until SIGINT or SIGTERM.
pub fn run(args: ServeArgs) -> Result<(), CliError> {
    init_logging(args.log_format);
    let pool_threads = args.pool_threads.unwrap_or_else(default_threads);
    let mut runtime = tokio::runtime::Builder::new_multi_thread();
    runtime
        .enable_all()
        .max_blocking_threads(pool_threads.max(1));
    if let Some(workers) = args.worker_threads {
        runtime.worker_threads(workers.max(1));
    }
    let runtime = runtime.build()?;
    let result = runtime.block_on(serve(args));
    runtime.shutdown_timeout(RUNTIME_SHUTDOWN_TIMEOUT);
    if result.is_ok() {
        tracing::info!("stopped");
    }
    result
}

async fn serve(args: ServeArgs) -> Result<(), CliError> {
    let state = build_state(&args)?;
    let config = server_config(&args);
    let app = crate::api::router(state.clone());
    let listener = tokio::net::TcpListener::bind(args.addr)
        .await
        .map_err(|err| CliError::Failed(format!("cannot listen on {}: {err}", args.addr)))?;
    let local = listener.local_addr()?;
    if config.max_connections < args.max_connections {
        tracing::warn!(
            requested = args.max_connections,
            effective = config.max_connections,
            "--max-connections lowered to fit the open-file limit"
        );
    }
    tracing::info!(
        addr = %local,
        max_vehicles = args.max_vehicles,
        max_body_bytes = args.max_body_bytes,
        request_timeout_ms = args.request_timeout_ms,
        pool_threads = args.pool_threads.unwrap_or_else(default_threads),
        pool_queue = args.pool_queue,
        max_connections = config.max_connections,
        header_read_timeout_ms = args.header_read_timeout_ms,
        idle_timeout_ms = args.idle_timeout_ms,
        accuracy_max_cost = args.accuracy_max_cost,
        "listening"
    );
    crate::api::server::serve(listener, app, state, config, shutdown_signal()).await?;
    Ok(())
}

/// Resolves on SIGINT (Ctrl-C) or, on Unix, SIGTERM.
async fn shutdown_signal() {
    let interrupt = async {
        if tokio::signal::ctrl_c().await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut signal) => {
                signal.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = interrupt => {},
        _ = terminate => {},
    }
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;
    use crate::cli::{Cli, Command};

    fn state(args: &[&str]) -> Result<AppState, CliError> {
        let cli = Cli::parse_from(["cmm-accuracy", "serve"].iter().chain(args));
        let Command::Serve(args) = cli.command else {
            unreachable!("parsed as serve")
        };
        build_state(&args)
    }

    /// One thread budget, set at start-up, reaches both the pool jobs and the predictor.
    #[test]
    fn job_threads_are_sized_once_and_passed_down() {
        let s = state(&["--job-threads", "3"]).unwrap();
        assert_eq!(s.job_threads, 3);
        assert_eq!(s.traffic.as_ref().unwrap().threads(), 3);
        let s = state(&[]).unwrap();
        assert_eq!(s.job_threads, crate::parallelism::available());
        assert!(state(&["--job-threads", "0"]).is_err());
    }
}
