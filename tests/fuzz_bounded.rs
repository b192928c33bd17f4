//! The bounded fuzz pass CI runs: the targets of `stitch4d::fuzz` (the ones cargo-fuzz runs
//! coverage-guided in `fuzz/`) fed seeded byte mutations of valid inputs, a fixed number of
//! executions each (deterministic: the same inputs every run). Passing means no panic and
//! no abort; each target prints its executions per second. `STITCH4D_FUZZ_SCALE=N`
//! multiplies the counts for a longer local run; `STITCH4D_FUZZ_SEEDS_DIR=fuzz/seeds` also
//! writes the seeds for the cargo-fuzz targets.
//!
//! The mutator is ours (in the spirit of libFuzzer's and AFL's havoc stage): bit flips,
//! interesting bytes, little-endian length fields overwritten with boundary values, inserted,
//! deleted, duplicated and truncated ranges, splices of two seeds.
#![allow(clippy::unwrap_used)]

mod bag_common;
use bag_common::*;
use std::time::Instant;
use stitch4d::bag::scene_bag::{pose_topic, SCENE_INFO_TOPIC};
use stitch4d::bag::{BagWriter, Qos, WriterOptions};
use stitch4d::msgs::convert::rgb8_image;
use stitch4d::msgs::geometry_msgs::PoseStamped;
use stitch4d::msgs::sensor_msgs::CompressedImage;
use stitch4d::msgs::std_msgs::Header;
use stitch4d::msgs::stitch4d::SceneInfo;
use stitch4d::msgs::RosMessage;
use stitch4d::util::Rng;

const INTERESTING_U32: [u32; 8] = [
    0,
    1,
    0x7f,
    0xff,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    0x0001_0000,
];

fn mutate(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut b = seeds[rng.below(seeds.len())].clone();
    for _ in 0..1 + rng.below(4) {
        let n = b.len();
        match rng.below(8) {
            0 if n > 0 => {
                let i = rng.below(n);
                b[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                b[i] = [0, 1, 0x7f, 0x80, 0xff][rng.below(5)];
            }
            2 if n >= 4 => {
                // a length or count field (4-aligned, as CDR and MCAP lay them out)
                let i = rng.below(n / 4) * 4;
                let v = INTERESTING_U32[rng.below(INTERESTING_U32.len())];
                b[i..i + 4].copy_from_slice(&v.to_le_bytes());
            }
            3 if n >= 8 => {
                let i = rng.below(n / 8) * 8;
                let v: u64 = [0, u64::MAX, 1 << 32, 3 << 30, n as u64 * 2][rng.below(5)];
                b[i..i + 8].copy_from_slice(&v.to_le_bytes());
            }
            4 => {
                let i = rng.below(n + 1);
                let k = 1 + rng.below(16);
                let ins: Vec<u8> = (0..k).map(|_| rng.below(256) as u8).collect();
                b.splice(i..i, ins);
            }
            5 if n > 1 => {
                let i = rng.below(n);
                let k = 1 + rng.below((n - i).min(64));
                b.drain(i..i + k);
            }
            6 if n > 1 => {
                let i = rng.below(n);
                let k = 1 + rng.below((n - i).min(64));
                let part = b[i..i + k].to_vec();
                let j = rng.below(n + 1);
                b.splice(j..j, part);
            }
            7 if n > 0 => {
                if rng.below(2) == 0 {
                    b.truncate(rng.below(n));
                } else {
                    // splice: the tail of another seed
                    let other = &seeds[rng.below(seeds.len())];
                    let i = rng.below(n);
                    let j = rng.below(other.len().max(1));
                    b.truncate(i);
                    b.extend_from_slice(other.get(j..).unwrap_or_default());
                }
            }
            _ => {}
        }
    }
    b
}

fn scale() -> usize {
    std::env::var("STITCH4D_FUZZ_SCALE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1)
}

/// Runs `target` on `n` mutations of `seeds` (and on the seeds themselves).
fn run(name: &str, seeds: &[Vec<u8>], n: usize, mut target: impl FnMut(&[u8])) {
    // `STITCH4D_FUZZ_SEEDS_DIR=fuzz/seeds` writes the seeds for the cargo-fuzz targets
    if let Some(dir) = std::env::var_os("STITCH4D_FUZZ_SEEDS_DIR") {
        let dir = std::path::Path::new(&dir).join(name);
        std::fs::create_dir_all(&dir).unwrap();
        for (i, s) in seeds.iter().enumerate() {
            std::fs::write(dir.join(format!("seed{i}")), s).unwrap();
        }
    }
    // crashes found by cargo-fuzz, kept as named regression inputs
    let regressions = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz_regressions")
        .join(name);
    let mut replayed = 0;
    if let Ok(dir) = std::fs::read_dir(&regressions) {
        for e in dir {
            let path = e.unwrap().path();
            eprintln!("fuzz {name}: regression {}", path.display());
            target(&std::fs::read(&path).unwrap());
            replayed += 1;
        }
    }
    let mut rng = Rng::new(0xf022 ^ name.len() as u64);
    let start = Instant::now();
    for s in seeds {
        target(s);
    }
    for _ in 0..n {
        let b = mutate(&mut rng, seeds);
        target(&b);
    }
    let dt = start.elapsed().as_secs_f64();
    eprintln!(
        "fuzz {name}: {} executions, {:.0} per s, {} seeds, {replayed} regression inputs",
        n + seeds.len(),
        (n + seeds.len()) as f64 / dt.max(1e-9),
        seeds.len()
    );
}

fn png(w: u32, h: u32) -> Vec<u8> {
    let mut out = Vec::new();
    image::RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8, y as u8, 7]))
        .write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)
        .unwrap();
    out
}

fn jpeg(w: u32, h: u32) -> Vec<u8> {
    let mut out = Vec::new();
    image::RgbImage::from_fn(w, h, |x, y| image::Rgb([x as u8, y as u8, 7]))
        .write_to(
            &mut std::io::Cursor::new(&mut out),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
    out
}

#[test]
fn fuzz_mcap_readers() {
    let dir = tempfile::tempdir().unwrap();
    let mut seeds = vec![];
    for (i, opts) in [
        WriterOptions {
            chunk_size: 1024,
            ..Default::default()
        },
        WriterOptions {
            chunk_size: 2048,
            compress: false,
            summary: false,
        },
    ]
    .iter()
    .enumerate()
    {
        let p = dir.path().join(format!("seed{i}.mcap"));
        write_scene(&p, 2, 2, opts);
        seeds.push(std::fs::read(&p).unwrap());
    }
    // a scene bag with png CompressedImages
    let p = dir.path().join("seed_png.mcap");
    let mut w = BagWriter::create(&p).unwrap();
    w.add_topic::<SceneInfo>(SCENE_INFO_TOPIC, &Qos::LATCHED)
        .unwrap();
    w.add_topic::<CompressedImage>("/cam0/image_raw/compressed", &Qos::DEFAULT)
        .unwrap();
    w.add_topic::<PoseStamped>(&pose_topic(0), &Qos::DEFAULT)
        .unwrap();
    w.write(SCENE_INFO_TOPIC, T0, &scene_info(1, 2)).unwrap();
    for f in 0..2 {
        let t = T0 + f as u64 * DT;
        let ci = CompressedImage {
            header: Header::new(t, "cam0"),
            format: "png".into(),
            data: png(W as u32, H as u32),
        };
        w.write("/cam0/image_raw/compressed", t, &ci).unwrap();
        let ps = PoseStamped {
            header: Header::new(t, "world"),
            pose: (&pose(0)).into(),
        };
        w.write(&pose_topic(0), t, &ps).unwrap();
    }
    w.finish().unwrap();
    seeds.push(std::fs::read(&p).unwrap());
    let scratch = dir.path().join("input.mcap");
    run("mcap", &seeds, 4000 * scale(), |b| {
        stitch4d::fuzz::mcap(b, &scratch)
    });
}

#[test]
fn fuzz_cdr_decoders() {
    let img = rgb8_image(Header::new(T0, "cam0"), &rgb(0, 0)).unwrap();
    let seeds = vec![
        scene_info(2, 3).encode(),
        img.encode(),
        PoseStamped {
            header: Header::new(T0, "world"),
            pose: (&pose(1)).into(),
        }
        .encode(),
        CompressedImage {
            header: Header::new(T0, "cam0"),
            format: "png".into(),
            data: png(4, 2),
        }
        .encode(),
        stitch4d::msgs::sensor_msgs::CameraInfo::default().encode(),
        stitch4d::msgs::stitch4d::EvalView::default().encode(),
        stitch4d::msgs::diagnostic_msgs::DiagnosticArray::default().encode(),
        stitch4d::msgs::sensor_msgs::PointCloud2::default().encode(),
    ];
    run("cdr", &seeds, 200_000 * scale(), stitch4d::fuzz::cdr);
}

#[test]
fn fuzz_image_conversion() {
    let head = |enc: u8, w: u16, h: u16, step: u16| {
        let mut v = vec![enc];
        v.extend(w.to_le_bytes());
        v.extend(h.to_le_bytes());
        v.extend(step.to_le_bytes());
        v.extend([0, 0]);
        v
    };
    let mut raw = head(0, 4, 2, 12);
    raw.extend([9u8; 24]);
    let mut float = head(5, 2, 2, 8);
    float.extend(1.5f32.to_le_bytes().repeat(4));
    let mut p = head(0, 0, 0, 0);
    p.extend(png(8, 4));
    let mut j = head(0, 0, 0, 0);
    j.extend(jpeg(16, 8));
    run(
        "image",
        &[raw, float, p, j],
        30_000 * scale(),
        stitch4d::fuzz::image,
    );
}
