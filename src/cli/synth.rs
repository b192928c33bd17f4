//! `stitch4d synth`: generate a procedural U-S4D-style scene and write its rosbag2 MCAP
//! bag (camera panoramas + poses, ground truth under /gt, evaluation views under /eval).

use crate::generate::{image_count, mini_preset, write_scene_bag, SceneOptions};
use crate::scene::{Area, EvalParams, SceneParams};
use anyhow::Context;
use clap::ValueEnum;
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum AreaArg {
    /// Dense urban intersection, frequent vehicles and pedestrians.
    Intersection,
    /// High-rise buildings and narrow streets.
    Residential,
    /// Peri-urban arterial road with long-range visibility.
    Arterial,
}

impl From<AreaArg> for Area {
    fn from(a: AreaArg) -> Self {
        match a {
            AreaArg::Intersection => Area::Intersection,
            AreaArg::Residential => Area::Residential,
            AreaArg::Arterial => Area::Arterial,
        }
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Preset {
    /// The bundled mini suite in bags/ (one scene per area, 256×128, 96 px eval views).
    Mini,
}

/// Generate a synthetic scene bag.
///
/// Examples:
///   stitch4d synth --area residential --seed 2 --out /tmp/res2.mcap
///   stitch4d synth --locations 3 --spacing 8 --erp-width 512 --out /tmp/three.mcap
///   stitch4d synth --preset mini --out-dir bags      (regenerates the bundled bags)
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Output bag (.mcap); written atomically.
    #[arg(long, required_unless_present = "preset")]
    pub out: Option<PathBuf>,
    /// Write a named preset set of bags into --out-dir instead of one bag.
    #[arg(long, value_enum, requires = "out_dir")]
    pub preset: Option<Preset>,
    /// Directory for --preset bags.
    #[arg(long)]
    pub out_dir: Option<PathBuf>,
    /// Urban area preset.
    #[arg(long, value_enum, default_value = "intersection")]
    pub area: AreaArg,
    /// Scene seed (two scenes per area in U-S4D = two seeds).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Number of camera locations along the street.
    #[arg(long, default_value_t = 2)]
    pub locations: usize,
    /// Distance between neighbouring cameras, metres.
    #[arg(long, default_value_t = 10.0)]
    pub spacing: f64,
    /// Camera height above the ground, metres.
    #[arg(long, default_value_t = 2.5)]
    pub camera_height: f64,
    /// Frames per camera.
    #[arg(long, default_value_t = 10)]
    pub frames: usize,
    /// Frame rate, Hz.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Panorama width in pixels (height = width / 2; the paper uses 1024).
    #[arg(long, default_value_t = 1024)]
    pub erp_width: usize,
    /// Colour samples per pixel (anti-aliasing; 4 = 2×2).
    #[arg(long, default_value_t = 4)]
    pub supersample: usize,
    /// Side of the square evaluation views, pixels.
    #[arg(long, default_value_t = 128)]
    pub eval_size: usize,
    /// Field of view of the evaluation views, degrees.
    #[arg(long, default_value_t = 90.0)]
    pub eval_fov: f64,
    /// Headings per evaluation viewpoint.
    #[arg(long, default_value_t = 4)]
    pub headings: usize,
    /// Skip the /gt depth and mask topics.
    #[arg(long)]
    pub no_ground_truth: bool,
    /// Skip the /eval/views topic.
    #[arg(long)]
    pub no_eval: bool,
    /// Evaluation views only on every n-th frame (keeps a long stream's bag small).
    #[arg(long, default_value_t = 1)]
    pub eval_every: usize,
}

impl Args {
    fn options(&self) -> SceneOptions {
        SceneOptions {
            scene: SceneParams {
                area: self.area.into(),
                seed: self.seed,
                locations: self.locations,
                spacing_m: self.spacing,
                camera_height_m: self.camera_height,
                frames: self.frames,
                fps: self.fps,
                erp_width: self.erp_width,
                erp_height: self.erp_width / 2,
                supersample: self.supersample,
                ..SceneParams::default()
            },
            eval: EvalParams {
                size: self.eval_size,
                fov_deg: self.eval_fov,
                headings: self.headings,
            },
            ground_truth: !self.no_ground_truth,
            eval_views: !self.no_eval,
            eval_supersample: None,
            eval_every: self.eval_every,
        }
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let jobs: Vec<(PathBuf, SceneOptions)> = match (args.preset, &args.out_dir, &args.out) {
        (Some(Preset::Mini), Some(dir), _) => {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            mini_preset()
                .into_iter()
                .map(|(name, o)| (dir.join(name), o))
                .collect()
        }
        (None, _, Some(out)) => vec![(out.clone(), args.options())],
        _ => anyhow::bail!("give --out FILE, or --preset NAME with --out-dir DIR"),
    };
    for (path, opts) in jobs {
        let total = image_count(&opts)?;
        let pb = crate::util::progress_bar(total, "synth");
        pb.set_message(path.display().to_string());
        let report = write_scene_bag(&opts, &path, &|n| pb.inc(n))
            .with_context(|| format!("writing {}", path.display()))?;
        pb.finish_and_clear();
        tracing::info!(
            "wrote {} ({} cameras × {} frames, {} eval views, {:.2} MB) in {:.1} s",
            report.path.display(),
            report.cameras,
            report.frames,
            report.eval_views,
            report.bytes as f64 / 1e6,
            report.seconds
        );
    }
    Ok(())
}
