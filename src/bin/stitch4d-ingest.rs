//! One camera's ingest node executable (`stitch4d ingest`); logic in `stitch4d::cli::ingest`.
fn main() -> std::process::ExitCode {
    stitch4d::cli::ingest_main()
}
