fn main() {
    restore_default_sigpipe();
    tvsyn_policy::one_thread_for_candle();
    // Training and generation allocate megabytes per step through candle (see its doc).
    tvsyn_policy::keep_freed_memory();
    if let Err(e) = tvsyn_cli::stop_on_signals() {
        eprintln!("warning: Ctrl-C and SIGTERM will end the process without saving: {e:#}");
    }
    if let Err(e) = tvsyn_cli::run(std::env::args_os()) {
        // clap errors (and --help, --version) print themselves with their own exit codes.
        if let Some(clap_error) = e.downcast_ref::<clap::Error>() {
            clap_error.exit();
        }
        eprintln!("error: {}", tvsyn_cli::error_line(&e));
        std::process::exit(1);
    }
}

/// Rust ignores SIGPIPE, so `tvsyn ... | head` would panic on the closed pipe; a command
/// line tool should end quietly instead, as the default action does.
fn restore_default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: resetting a signal to its default action at start-up, before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}
