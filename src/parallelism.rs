//! The parallelism budget: how many threads the process may use, sized once at start-up.
//!
//! Parallel domain code (`theory::simulate`, `traffic::predict`, `traffic::map`,
//! `traffic::bsmp1`) never asks the OS how many cores there are: it takes a thread count
//! from its caller. The count comes from [`available`], called once by the front end
//! (`cli::serve::build_state`, the `ingest`, `report` and `simulate` commands), and is passed
//! down: the server keeps it as `AppState::job_threads` (the threads one compute-pool job
//! may use) and gives it to the accuracy service. So the OS threads of a busy server are at
//! most pool threads × job threads, both set at start-up (`serve --pool-threads`,
//! `--job-threads`). Results never depend on a thread count (per-draw seeds).

/// The number of CPUs the process may run on (`std::thread::available_parallelism`), or 1
/// when it cannot be told.
pub fn available() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}
