fn main() {
    if let Err(e) = railnav::cli::main() {
        eprintln!("railnav: error: {e:#}");
        std::process::exit(1);
    }
}
