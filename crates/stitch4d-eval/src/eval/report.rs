//! Owns the evaluation reports: the markdown table in the layout of the Stitch4D paper's
//! Table 1 (methods as rows; setting × condition × metric as columns) for the suite mean
//! and per scene, the JSON document `{"scenes":[…],"mean":{…}}`, and the PNG contact
//! sheets (render | ground truth | error) per scene, method and setting.
//!
//! Every markdown report states the depth provider used for training and the depth /
//! mask diagnostics against ground truth; LPIPS is printed as "n/a" (JSON null) when no
//! weights were given — never as 0.

use super::protocol::{
    CellMetrics, Cells, Condition, ProtocolError, Setting, SuiteReport, FLAT_MEAN_COLOUR,
    PER_LOCATION_NEAREST,
};
use crate::img::{contact_sheet, ImageF32};
use crate::method::MethodKind;
use std::fmt::Write as _;
use std::path::Path;

/// |render − gt| scaled ×4 (clamped) so small errors are visible.
pub fn error_image(r: &ImageF32, g: &ImageF32) -> ImageF32 {
    ImageF32 {
        width: r.width,
        height: r.height,
        channels: r.channels,
        data: r
            .data
            .iter()
            .zip(&g.data)
            .map(|(a, b)| ((a - b).abs() * 4.0).min(1.0))
            .collect(),
    }
}

/// Writes one sheet: a row per view, columns render | ground truth | error.
pub fn write_contact_sheet(
    path: &Path,
    rows: &[(ImageF32, ImageF32)],
) -> Result<(), ProtocolError> {
    let errs: Vec<ImageF32> = rows.iter().map(|(r, g)| error_image(r, g)).collect();
    let grid: Vec<Vec<&ImageF32>> = rows
        .iter()
        .zip(&errs)
        .map(|((r, g), e)| vec![r, g, e])
        .collect();
    let sheet = contact_sheet(&grid, 2);
    let werr = |detail: String| ProtocolError::Write {
        path: path.display().to_string(),
        detail,
    };
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(|e| werr(e.to_string()))?;
    }
    sheet.save_png(path).map_err(|e| werr(e.to_string()))
}

fn fmt_cell(c: Option<&CellMetrics>) -> [String; 3] {
    match c {
        None => ["–".into(), "–".into(), "–".into()],
        Some(c) => [
            format!("{:.2}", c.psnr),
            format!("{:.3}", c.ssim),
            c.lpips
                .map(|l| format!("{l:.3}"))
                .unwrap_or_else(|| "n/a".into()),
        ],
    }
}

/// The Table-1-layout markdown table of `cells`.
pub fn markdown_table(cells: &Cells) -> String {
    table(cells, Condition::name, "")
}

/// The same table over the dynamic-region cells ([`Condition::dynamic_name`]), or `None`
/// when no cell has one (a bag without evaluation masks).
pub fn markdown_dynamic_table(cells: &Cells) -> Option<String> {
    let any = cells.values().flat_map(|st| st.values()).any(|cs| {
        Condition::ALL
            .iter()
            .any(|c| cs.contains_key(c.dynamic_name()))
    });
    any.then(|| table(cells, Condition::dynamic_name, " dynamic"))
}

/// What the dynamic-region tables score, printed above them.
const DYNAMIC_NOTE: &str = "Dynamic regions only (ground-truth masks of the evaluation \
     views, evaluation only; `eval::regions`): PSNR over the moving agents' pixels, SSIM map \
     averaged over them, LPIPS on a square crop (≥ 32 px) around them; views with fewer \
     than 16 dynamic pixels are not scored (views per cell in report.json).";

/// One table: rows are methods, columns setting × the condition key `key` gives.
fn table(cells: &Cells, key: fn(Condition) -> &'static str, label: &str) -> String {
    let mut s = String::new();
    let cols: Vec<(Setting, Condition)> = Setting::ALL
        .iter()
        .flat_map(|&se| Condition::ALL.iter().map(move |&c| (se, c)))
        .collect();
    s.push_str("| Method |");
    for (se, c) in &cols {
        let _ = write!(
            s,
            " {} / {}{label} PSNR↑ | SSIM↑ | LPIPS↓ |",
            se.name(),
            c.name()
        );
    }
    s.push('\n');
    s.push_str("|---|");
    for _ in &cols {
        s.push_str("---:|---:|---:|");
    }
    s.push('\n');
    let names = MethodKind::ALL
        .iter()
        .map(|m| m.name())
        .chain([PER_LOCATION_NEAREST, FLAT_MEAN_COLOUR]);
    for name in names {
        let Some(row) = cells.get(name) else {
            continue;
        };
        let label = if name == PER_LOCATION_NEAREST || name == FLAT_MEAN_COLOUR {
            format!("*{name} (reference)*")
        } else {
            name.to_string()
        };
        let _ = write!(s, "| {label} |");
        for (se, c) in &cols {
            let v = row.get(se.name()).and_then(|x| x.get(key(*c)));
            for f in fmt_cell(v) {
                let _ = write!(s, " {f} |");
            }
        }
        s.push('\n');
    }
    s
}

/// Trajectory PSNR / SSIM / LPIPS per camera-to-camera segment (networks of more than
/// two cameras), or `None` when no cell has segments.
pub fn markdown_segment_table(cells: &Cells) -> Option<String> {
    let mut segments: Vec<usize> = Vec::new();
    for cs in cells.values().flat_map(|st| st.values()) {
        for k in cs.keys() {
            if let Some(n) = k
                .strip_prefix("trajectory-segment")
                .and_then(|d| d.parse().ok())
            {
                if !segments.contains(&n) {
                    segments.push(n);
                }
            }
        }
    }
    if segments.is_empty() {
        return None;
    }
    segments.sort_unstable();
    let mut s = String::from("| Method |");
    for se in Setting::ALL {
        for k in &segments {
            let _ = write!(s, " {} / segment {k} PSNR↑ | SSIM↑ | LPIPS↓ |", se.name());
        }
    }
    s.push_str("\n|---|");
    for _ in 0..Setting::ALL.len() * segments.len() {
        s.push_str("---:|---:|---:|");
    }
    s.push('\n');
    for (name, row) in cells {
        let _ = write!(s, "| {name} |");
        for se in Setting::ALL {
            for k in &segments {
                let v = row
                    .get(se.name())
                    .and_then(|x| x.get(&super::protocol::segment_key(*k)));
                for f in fmt_cell(v) {
                    let _ = write!(s, " {f} |");
                }
            }
        }
        s.push('\n');
    }
    Some(s)
}

/// A results section: the whole-view table, then the dynamic-region and per-segment ones
/// when there are any.
fn tables(cells: &Cells) -> String {
    let mut s = markdown_table(cells);
    if let Some(d) = markdown_dynamic_table(cells) {
        let _ = write!(s, "\n{DYNAMIC_NOTE}\n\n{d}");
    }
    if let Some(t) = markdown_segment_table(cells) {
        let _ = write!(
            s,
            "\nTrajectory views per camera-to-camera segment (segment k joins cameras k and k + 1):\n\n{t}"
        );
    }
    s
}

/// The distinct values of `it`, in first-seen order.
fn distinct<'a>(it: impl Iterator<Item = &'a str>) -> Vec<&'a str> {
    let mut v: Vec<&str> = Vec::new();
    for x in it {
        if !v.contains(&x) {
            v.push(x);
        }
    }
    v
}

/// The whole markdown report: suite mean, then each scene with its depth provider,
/// diagnostics and timings.
pub fn markdown_report(suite: &SuiteReport, lpips_path: Option<&Path>) -> String {
    let mut s = String::from("# Stitch4D evaluation\n\n");
    let providers = distinct(suite.scenes.iter().map(|x| x.depth_provider.as_str()));
    let _ = writeln!(
        s,
        "Depth provider used for training: {}.",
        providers.join(", ")
    );
    if suite.scenes.iter().any(|x| x.depth_upper_bound) {
        s.push_str(
            "\n**UPPER BOUND: training used simulator ground-truth depth, not estimated depth; \
             these numbers are not comparable to the protocol's results.**\n",
        );
    }
    for x in &suite.scenes {
        if let Some(e) = &x.evaluation_views {
            let _ = writeln!(s, "\n**{}**: {e}.", x.name);
        }
        if !x.input_warnings.is_empty() {
            let _ = writeln!(
                s,
                "\n**{}: damaged or incomplete input**; the numbers below are of what could be read:",
                x.name
            );
            for w in &x.input_warnings {
                let _ = writeln!(s, "- {w}");
            }
        }
    }
    match lpips_path {
        Some(p) => {
            let _ = writeln!(s, "\nLPIPS: v0.1 AlexNet, weights `{}`.", p.display());
        }
        None => s.push_str("\nLPIPS: n/a (no weights given; JSON null).\n"),
    }
    if let Some(x) = suite.scenes.first() {
        let _ = writeln!(
            s,
            "\nProfile `{}`, appearance {}, pose noise {:.0} % of the spacing, full-setting \
             evaluation every {} frame(s); temporal setting evaluates frames with index % 4 == 3.",
            x.profile,
            x.appearance,
            x.pose_noise * 100.0,
            x.full_eval_stride
        );
        let _ = writeln!(
            s,
            "\nFair budget: every method gets {} optimiser steps × {} views per scene \
             (`per-location`: {} steps / number of locations each, schedules scaled) and \
             the same Gaussian caps in total ({} initial points and {} Gaussians per \
             location; joint models get the number of locations × these).",
            x.steps_per_scene,
            x.batch_size,
            x.steps_per_scene,
            x.init_points_per_location,
            x.max_gaussians_per_location
        );
    }
    let renders = distinct(
        suite
            .scenes
            .iter()
            .filter_map(|x| x.per_location_render.as_deref()),
    );
    if renders.contains(&"union") {
        s.push_str(
            "\n`per-location` renders all per-location sets placed together in the world \
             frame (the paper's \"w/o MVJOM, MVBM\"). `per-location-nearest` (reference, \
             not a baseline) scores the same trained sets with each render using only the \
             set of the nearest location.\n",
        );
    }
    if suite.mean.contains_key(FLAT_MEAN_COLOUR) {
        s.push_str(
            "\n`flat-mean-colour` (reference, not a method) scores each evaluation view \
             replaced by one colour, the mean of its own ground truth: the floor a \
             reconstruction must clear (PSNR and SSIM only).\n",
        );
    }
    if renders.contains(&"nearest") {
        s.push_str(
            "\n**`per-location` rendered each view with the nearest location's set only**: \
             with full appearance each set has its own feature decoder, so their union \
             cannot be rasterised as one; this is a stronger baseline than the paper's.\n",
        );
    }
    let _ = writeln!(
        s,
        "\n## Mean over {} scene(s)\n\n{}",
        suite.scenes.len(),
        tables(&suite.mean)
    );
    for (g, group) in &suite.groups {
        let _ = writeln!(
            s,
            "## Mean over the {g} scenes ({}){}\n\n{}",
            group.scenes.join(", "),
            match g.as_str() {
                "s1" => ": the bundled scenes the method was tuned on",
                "s2" => ": generated by `stitch4d synth --seed 2`, never tuned on",
                _ => "",
            },
            tables(&group.mean)
        );
    }
    for sc in &suite.scenes {
        let _ = writeln!(s, "## {} ({})\n", sc.name, sc.area);
        let _ = writeln!(s, "Depth provider: {}.\n", sc.depth_provider);
        for (se, d) in &sc.diagnostics {
            let _ = writeln!(
                s,
                "- {se}: depth AbsRel {:.3}, δ<1.25 {:.3} (vs /gt depth); dynamic-mask IoU {:.3}; \
                 bridges disjoint from eval viewpoints: {} (nearest {:.2} m)",
                d.depth_abs_rel,
                d.depth_delta1,
                d.mask_iou,
                d.bridges_disjoint_from_eval,
                d.bridge_min_eval_distance_m
            );
            if let Some(f) = d.depth_filled {
                let _ = writeln!(
                    s,
                    "  - stereo's filled pixels: AbsRel {:.3}, δ<1.25 {:.3}",
                    f.abs_rel, f.delta1
                );
            }
            for r in &d.refined_depth {
                let _ = writeln!(
                    s,
                    "  - {} depth refinement round {} (after {} steps): AbsRel {:.3}, δ<1.25 {:.3}; \
                     on the stereo's filled pixels {:.3}, {:.3}",
                    r.method,
                    r.round,
                    r.after_steps,
                    r.all.abs_rel,
                    r.all.delta1,
                    r.filled.abs_rel,
                    r.filled.delta1
                );
            }
        }
        for (se, t) in &sc.timings {
            let tr: Vec<String> = t
                .train_s
                .iter()
                .map(|(m, v)| format!("{m} {v:.1} s"))
                .collect();
            let _ = writeln!(
                s,
                "- {se} timings: build {:.1} s (masks {:.1}, depth {:.1}, bridges {:.1}, views {:.1}); train: {}",
                t.build_s,
                t.build.masks_s,
                t.build.depth_s,
                t.build.bridges_s,
                t.build.views_s,
                tr.join(", ")
            );
        }
        let _ = writeln!(s, "- total {:.1} s\n\n{}", sc.total_s, tables(&sc.metrics));
    }
    s
}

/// The JSON document `{"scenes":[…],"mean":{…}}`.
pub fn json_report(suite: &SuiteReport) -> serde_json::Value {
    let mut doc = serde_json::json!({
        "scenes": suite.scenes,
        "mean": suite.mean,
    });
    if !suite.groups.is_empty() {
        doc["groups"] = serde_json::json!(suite.groups);
    }
    doc
}

/// Writes `report.md`, per-scene `<scene>.md`, `report.json` (results only: byte-identical
/// for the same inputs, seed and profile) and `timings.json` (wall clock) into `out`.
pub fn write_reports(
    out: &Path,
    suite: &SuiteReport,
    lpips_path: Option<&Path>,
) -> Result<serde_json::Value, ProtocolError> {
    let werr = |p: &Path, e: std::io::Error| ProtocolError::Write {
        path: p.display().to_string(),
        detail: e.to_string(),
    };
    std::fs::create_dir_all(out).map_err(|e| werr(out, e))?;
    let md = markdown_report(suite, lpips_path);
    let p = out.join("report.md");
    std::fs::write(&p, md).map_err(|e| werr(&p, e))?;
    for sc in &suite.scenes {
        let one = SuiteReport::new(vec![sc.clone()]);
        let p = out.join(format!("{}.md", sc.name));
        std::fs::write(&p, markdown_report(&one, lpips_path)).map_err(|e| werr(&p, e))?;
    }
    let json = json_report(suite);
    let p = out.join("report.json");
    let text = serde_json::to_string_pretty(&json).map_err(|e| ProtocolError::Write {
        path: p.display().to_string(),
        detail: e.to_string(),
    })?;
    std::fs::write(&p, text).map_err(|e| werr(&p, e))?;
    let p = out.join("timings.json");
    let text =
        serde_json::to_string_pretty(&timings_report(suite)).map_err(|e| ProtocolError::Write {
            path: p.display().to_string(),
            detail: e.to_string(),
        })?;
    std::fs::write(&p, text).map_err(|e| werr(&p, e))?;
    Ok(json)
}

/// The wall-clock document `{"scenes":[{"name", "total_s", "settings": {setting →
/// timings}}]}` (`timings.json`): kept apart from `report.json`, whose bytes depend only on
/// the inputs, seed and profile.
pub fn timings_report(suite: &SuiteReport) -> serde_json::Value {
    let scenes: Vec<serde_json::Value> = suite
        .scenes
        .iter()
        .map(|sc| {
            serde_json::json!({
                "name": sc.name,
                "total_s": sc.total_s,
                "settings": sc.timings,
            })
        })
        .collect();
    serde_json::json!({ "scenes": scenes })
}
