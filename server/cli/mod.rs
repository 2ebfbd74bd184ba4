//! Subcommand implementations: read files, call the library, print results.

pub mod calibrate;
pub mod export;
pub mod keys;
pub mod report;
pub mod serve;
pub mod service;
pub mod sim;

/// Ctrl-C, or SIGTERM on Unix.
pub async fn shutdown_signal() {
    // A handler that cannot be installed must not read as a signal: wait forever instead.
    let ctrl_c = async {
        if tokio::signal::ctrl_c().await.is_err() {
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {}
        () = term => {}
    }
}
