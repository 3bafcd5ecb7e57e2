fn main() {
    if let Err(e) = tvsyn_cli::run(std::env::args_os()) {
        // clap errors (and --help, --version) print themselves with their own exit codes.
        if let Some(clap_error) = e.downcast_ref::<clap::Error>() {
            clap_error.exit();
        }
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
