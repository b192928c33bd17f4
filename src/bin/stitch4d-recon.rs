//! The reconstruction node executable (`stitch4d recon`); logic in `stitch4d::cli::recon`.
fn main() -> std::process::ExitCode {
    stitch4d::cli::recon_main()
}
