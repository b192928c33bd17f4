use super::*;

/// Writes full-size previews to /tmp (run with `--ignored --nocapture`).
#[test]
#[ignore]
fn preview_images() {
    for area in Area::ALL {
        for seed in [0u64, 1] {
            let p = SceneParams {
                area,
                seed,
                ..Default::default()
            };
            let t0 = std::time::Instant::now();
            let s = Scene::new(&p);
            let b = t0.elapsed().as_secs_f64();
            let t1 = std::time::Instant::now();
            let r = s.render_erp(&s.camera_poses()[0], 0.0, p.erp(), p.supersample);
            println!(
                "{} seed {seed}: build {b:.3}s render {:.3}s prims {} agents {}",
                area.name(),
                t1.elapsed().as_secs_f64(),
                s.layout.prims.len(),
                s.layout.agents.len()
            );
            r.rgb
                .save_png(std::path::Path::new(&format!(
                    "/tmp/scene_{}_{seed}.png",
                    area.name()
                )))
                .unwrap();
            if seed == 0 {
                r.depth
                    .normalized_for_view(60.0)
                    .save_png(std::path::Path::new(&format!(
                        "/tmp/scene_{}_depth.png",
                        area.name()
                    )))
                    .unwrap();
                r.dynamic_mask
                    .save_png(std::path::Path::new(&format!(
                        "/tmp/scene_{}_mask.png",
                        area.name()
                    )))
                    .unwrap();
            }
        }
    }
}

#[test]
#[ignore]
fn timing_breakdown() {
    for area in Area::ALL {
        for (ss, sh) in [(4, true), (4, false), (1, true), (1, false)] {
            let p = SceneParams {
                area,
                supersample: ss,
                shadows: sh,
                ..Default::default()
            };
            let r = bench::run_render_bench(&p, 3);
            println!(
                "{} ss {ss} shadows {sh}: median {:.3} min {:.3}",
                area.name(),
                r.median_s,
                r.min_s
            );
        }
    }
}

#[test]
#[ignore]
fn one_render() {
    let area: Area = std::env::var("AREA")
        .unwrap_or("intersection".into())
        .parse()
        .unwrap();
    let p = SceneParams {
        area,
        ..Default::default()
    };
    let r = bench::run_render_bench(&p, 2);
    println!("{} median {:.3}", area.name(), r.median_s);
}
