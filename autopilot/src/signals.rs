//! Ctrl-C and SIGTERM: registered at once (so that a signal during start-up is not lost) and
//! reported once, from a thread of their own, to whoever asked.

/// Registers SIGINT and SIGTERM now (so a signal arriving during start-up is not lost) and
/// calls `on_signal` from a thread of its own when the first one arrives.
pub fn watch_interrupt<F>(on_signal: F) -> std::io::Result<()>
where
    F: FnOnce() + Send + 'static,
{
    use tokio::signal::unix::{SignalKind, signal};
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let (mut int, mut term) = {
        let _guard = rt.enter();
        let int = signal(SignalKind::interrupt())?;
        let term = signal(SignalKind::terminate())?;
        (int, term)
    };
    std::thread::spawn(move || {
        rt.block_on(async {
            tokio::select! {
                _ = int.recv() => {}
                _ = term.recv() => {}
            }
        });
        on_signal();
    });
    Ok(())
}
