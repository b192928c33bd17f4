//! The `stitch4d` command line; all logic lives in the library (`stitch4d::cli`).
fn main() -> std::process::ExitCode {
    stitch4d::cli::main()
}
