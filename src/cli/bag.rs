//! Owns `stitch4d bag`: inspecting bags (`bag info BAG [--json]`) and importing recordings
//! of real cameras into scene bags (`bag import RECORDING --rig CONFIG -o OUT`).

use anyhow::Context;
use std::path::PathBuf;

/// Inspect bags; import recordings of real cameras.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    pub command: BagCommand,
}

#[derive(clap::Subcommand, Debug)]
pub enum BagCommand {
    /// Topics, types, message counts and time range of a bag (an .mcap file or a rosbag2
    /// directory; from the summary section when present, else by one streaming pass).
    Info {
        /// The .mcap file or rosbag2 directory.
        file: PathBuf,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Read the whole bag and verify it: every chunk's size and CRC, every record inside,
    /// every message of a known type decoded (images to pixels, within the input limits).
    /// `bag info` reads only the summary and cannot see damage; this can. Exit status 1
    /// when anything is damaged, truncated or undecodable, with byte offsets (chunks) and
    /// topic + message index (messages).
    Check {
        /// The .mcap file or rosbag2 directory.
        file: PathBuf,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Turn a recording of real cameras (`ros2 bag record` of sensor_msgs/Image or
    /// CompressedImage streams, poses from PoseStamped topics, /tf_static or the config;
    /// no /scene/info needed) into a scene bag that `train`, `eval`, `inspect` and
    /// `replay` take. The cameras are those of a launch config (launch_configs/*.yaml):
    /// image topics, pose sources, camera height, and the sync settings of its `bridge`
    /// section (ApproximateTime, as the live bridge node). Frames are checked like the
    /// live ingest node's; every message not used is counted by camera and reason.
    ///
    ///   stitch4d bag import rec/ --rig launch_configs/two_cameras.yaml -o street.mcap
    #[command(verbatim_doc_comment)]
    Import {
        /// The recording: an .mcap file or a rosbag2 directory (metadata.yaml + .mcap).
        recording: PathBuf,
        /// Launch config naming the cameras.
        #[arg(long)]
        rig: PathBuf,
        /// Output scene bag: FILE.mcap, or a rosbag2 directory (any other name).
        #[arg(short, long)]
        out: PathBuf,
        /// Print the import report as JSON instead of a table.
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
        BagCommand::Check { file, json } => {
            let rep =
                crate::bag::check(&file).with_context(|| format!("checking {}", file.display()))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&rep)?);
            } else {
                print!("{}", rep.to_table());
            }
            if rep.ok() {
                Ok(())
            } else {
                anyhow::bail!(
                    "{} is damaged: {} damaged chunk(s)/record(s), {} undecodable message(s){}",
                    file.display(),
                    rep.damage.len(),
                    rep.undecodable,
                    if rep.truncated { ", truncated" } else { "" }
                )
            }
        }
        BagCommand::Import {
            recording,
            rig,
            out,
            json,
        } => {
            let rep = import_with_rig(&recording, &rig, &out)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&rep)?);
            } else {
                print!("{}", rep.to_table());
            }
            Ok(())
        }
    }
}

/// Loads the launch config `rig` and imports `recording` into `out` (shared by `bag
/// import` and the `--rig` option of `train` and `eval`).
pub fn import_with_rig(
    recording: &std::path::Path,
    rig: &std::path::Path,
    out: &std::path::Path,
) -> anyhow::Result<crate::recording::ImportReport> {
    let cfg = crate::launch::LaunchConfig::load(rig).map_err(anyhow::Error::msg)?;
    let rig = crate::recording::RecordingRig {
        cameras: &cfg.cameras,
        world_frame: &cfg.world_frame,
        bridge: &cfg.bridge,
    };
    let rep = crate::recording::import(recording, &rig, out)
        .with_context(|| format!("importing {}", recording.display()))?;
    tracing::info!(
        "imported {} frame sets of {} cameras into {} ({} camera messages not used)",
        rep.sets,
        rep.cameras.len(),
        rep.scene_bag,
        rep.lost()
    );
    Ok(rep)
}
