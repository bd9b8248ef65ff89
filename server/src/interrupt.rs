//! Ctrl-C or SIGTERM during a command: the partial outputs it registered
//! ([`engine::partial`]) are removed, and the process exits with status 130, so an
//! interrupted `dsm`, `sim` or `gt` leaves nothing half-written behind. `serve` and `demo`
//! shut down gracefully on their own and do not install this.

use std::io::Write;

/// Exit status of a run ended by an interrupt (128 + SIGINT, as shells report it).
pub const INTERRUPTED_EXIT_CODE: i32 = 130;

/// Starts the thread that waits for SIGINT/SIGTERM. Until a signal arrives it only waits.
pub fn install() {
    let spawned = std::thread::Builder::new()
        .name("interrupt".into())
        .spawn(|| {
            let runtime = match tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
            {
                Ok(runtime) => runtime,
                Err(e) => {
                    tracing::warn!("no interrupt handler (partial outputs stay on Ctrl-C): {e}");
                    return;
                }
            };
            runtime.block_on(wait_for_signal());
            let removed = engine::partial::REGISTRY.remove_registered();
            let mut err = std::io::stderr();
            let _ = writeln!(err);
            for path in &removed {
                let _ = writeln!(
                    err,
                    "interrupted: removed the partial output {}",
                    path.display()
                );
            }
            let _ = writeln!(err, "interrupted");
            let _ = err.flush();
            // SAFETY: _exit only ends the process; GDAL/PROJ/libtorch destructors must not run
            // under threads still using them (see main).
            unsafe { libc::_exit(INTERRUPTED_EXIT_CODE) }
        });
    if let Err(e) = spawned {
        tracing::warn!("no interrupt handler (partial outputs stay on Ctrl-C): {e}");
    }
}

async fn wait_for_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = terminate => {}
    }
}
