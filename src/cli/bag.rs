//! Owns `stitch4d bag`: inspecting rosbag2 MCAP bags (`bag info FILE [--json]`).

use anyhow::Context;
use std::path::PathBuf;

/// Inspect rosbag2 MCAP bags.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub command: BagCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum BagCommand {
    /// Topics, types, message counts and time range of a bag (from its summary section
    /// when present, else by one streaming pass).
    Info {
        /// The .mcap file.
        file: PathBuf,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        BagCommand::Info { file, json } => {
            let info =
                crate::bag::info(&file).with_context(|| format!("reading {}", file.display()))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&info)?);
            } else {
                print!("{}", info.to_table());
            }
            Ok(())
        }
    }
}
