//! Tests of `synth` (the generator's scene-bag writer, in `stitch4d-scene`) that read the
//! bags it writes back through the layers above it: the training reader and the
//! evaluation views of the protocol.

use crate::bag::ground_truth::EvalViewReader;
use crate::bag::scene_bag::SceneBagWriter;
use crate::generate::*;
use crate::img::ImageF32;
use crate::scene::{EvalParams, Scene, SceneParams};
use crate::training_reader::TrainingReader;

fn tiny() -> SceneOptions {
    SceneOptions {
        scene: SceneParams {
            erp_width: 32,
            erp_height: 16,
            frames: 2,
            supersample: 1,
            spacing_m: 3.0,
            ..SceneParams::default()
        },
        eval: EvalParams {
            size: 8,
            headings: 2,
            ..EvalParams::default()
        },
        ..SceneOptions::default()
    }
}

#[test]
fn writes_a_readable_deterministic_bag() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    let opts = tiny();
    let ra = write_scene_bag(&opts, &a, &|_| {}).unwrap();
    write_scene_bag(&opts, &b, &|_| {}).unwrap();
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    // 2 positions strictly between cameras 3 m apart, 2 headings; 2 cameras × 2 headings seen
    assert_eq!(ra.eval_views, 2 * (2 * 2 + 2 * 2));
    assert_eq!(image_count(&opts).unwrap(), 2 * (2 + 8));
    // evaluation views on every 2nd frame: frame 0 only
    let sparse = SceneOptions {
        eval_every: 2,
        ..tiny()
    };
    let c = dir.path().join("c.mcap");
    let rc = write_scene_bag(&sparse, &c, &|_| {}).unwrap();
    assert_eq!(rc.eval_views, 2 * 2 + 2 * 2);
    assert_eq!(image_count(&sparse).unwrap(), 2 * 2 + 8);
    let frames: Vec<u32> = EvalViewReader::open(&c)
        .unwrap()
        .map(|v| v.unwrap().frame)
        .collect();
    assert!(
        !frames.is_empty() && frames.iter().all(|&f| f == 0),
        "{frames:?}"
    );
    let reader = TrainingReader::open(&a).unwrap();
    assert_eq!(reader.info().num_cameras, 2);
    let sets: Vec<_> = reader.collect::<Result<Vec<_>, _>>().unwrap();
    assert_eq!(sets.len(), 2);
    assert_eq!(sets[1].stamp_ns, 100_000_000);
    let views: Vec<_> = EvalViewReader::open(&a)
        .unwrap()
        .collect::<Result<Vec<_>, _>>()
        .unwrap();
    assert_eq!(views.len(), ra.eval_views);
    let traj: Vec<_> = views
        .iter()
        .filter(|v| v.condition == "trajectory")
        .collect();
    let max_vp = traj.iter().map(|v| v.viewpoint).max().unwrap();
    assert_eq!(max_vp, 1);
    assert!(traj.iter().all(|v| v.offset_m > 0.0 && v.offset_m < 3.0));
}

/// Each evaluation view's dynamic mask is written after it, names its view and is the
/// generator's own mask of that view; the protocol's reader attaches it; without
/// ground truth none is written.
#[test]
fn evaluation_views_carry_their_dynamic_masks() {
    let dir = tempfile::tempdir().unwrap();
    let opts = SceneOptions {
        eval: EvalParams {
            size: 24,
            headings: 4,
            ..EvalParams::default()
        },
        ..tiny()
    };
    let a = dir.path().join("a.mcap");
    write_scene_bag(&opts, &a, &|_| {}).unwrap();
    let views = crate::eval::protocol::read_eval_views(&a).unwrap();
    let scene = Scene::try_new(&opts.scene).unwrap();
    let vps = scene.eval_viewpoints(&opts.eval);
    let mut set = 0;
    for (i, v) in views.iter().enumerate() {
        let vp = &vps[i % vps.len()];
        let r = scene.render_pinhole(&vp.camera, scene.frame_time(v.frame), 1);
        let m = v.dynamic_mask.as_ref().expect("every view has its mask");
        assert_eq!(m.data, r.dynamic_mask.data, "view {i}");
        set += m.data.iter().filter(|&&x| x == 1.0).count();
    }
    assert!(set > 0, "some agent is in view");
    let b = dir.path().join("b.mcap");
    let no_gt = SceneOptions {
        ground_truth: false,
        ..opts
    };
    write_scene_bag(&no_gt, &b, &|_| {}).unwrap();
    let views = crate::eval::protocol::read_eval_views(&b).unwrap();
    assert!(!views.is_empty() && views.iter().all(|v| v.dynamic_mask.is_none()));
}

/// A mask naming no view, of the wrong size, or a second one for a view: the reader
/// refuses the bag naming the view and the fault.
#[test]
fn bad_evaluation_masks_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let opts = tiny();
    let scene = Scene::try_new(&opts.scene).unwrap();
    let vp = scene.eval_viewpoints(&opts.eval).remove(0);
    let (view, mask) = eval_view_message(&scene, &vp, 0, 0, 1).unwrap();
    let cases: [(&str, usize, ImageF32); 3] = [
        ("a dynamic mask for view 7 of 1", 7, mask.clone()),
        (
            "dynamic mask 5x5 but the view is 8x8",
            0,
            ImageF32::new(5, 5, 1),
        ),
        ("a second dynamic mask", 0, mask.clone()),
    ];
    for (k, (want, index, m)) in cases.into_iter().enumerate() {
        let path = dir.path().join(format!("bad{k}.mcap"));
        let mut w = SceneBagWriter::create(&path, &scene_info(&scene)).unwrap();
        for (cam, pose) in scene.camera_poses().iter().enumerate() {
            let r = scene.render_erp(pose, 0.0, scene.params().erp(), 1);
            w.write_camera(cam, 0, &r.rgb, pose).unwrap();
        }
        w.write_eval_view(&view).unwrap();
        if k == 2 {
            w.write_eval_mask(0, 0, &mask).unwrap();
        }
        w.write_eval_mask(index, 0, &m).unwrap();
        w.finish().unwrap();
        let err = crate::eval::protocol::read_eval_views(&path).unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains(want) && text.contains("evaluation view"),
            "{text}"
        );
    }
}
