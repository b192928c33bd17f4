//! The bridge node executable (`stitch4d bridge`); logic in `stitch4d::cli::bridge`.
fn main() -> std::process::ExitCode {
    stitch4d::cli::bridge_main()
}
