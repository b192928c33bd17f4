//! Protocol edges that cargo-mutants showed unguarded: evaluation views whose image does
//! not match their CameraInfo are refused (either dimension), and the ground-truth depth
//! upper bound is named as such in every report and really is the simulator's depth.
#![allow(clippy::unwrap_used)]

mod bag_common;
mod eval_common;

use stitch4d::bag::scene_bag::SceneBagWriter;
use stitch4d::eval::protocol::{
    evaluate_scene, read_eval_views, DepthChoice, ProtocolError, Setting,
};
use stitch4d::method::MethodKind;
use stitch4d::msgs::sensor_msgs::{CameraInfo, Image};
use stitch4d::msgs::std_msgs::Header;
use stitch4d::msgs::stitch4d::EvalView;

/// A 6×4 rgb8 seen view whose CameraInfo says `ci_w`×`ci_h`.
fn view(ci_w: usize, ci_h: usize) -> EvalView {
    let stamp = bag_common::T0;
    let pin = stitch4d::geometry::Pinhole::from_fov(ci_w, ci_h, 70.0);
    EvalView {
        header: Header::new(stamp, "world"),
        condition: "seen".into(),
        frame: 0,
        viewpoint: 0,
        segment: 0,
        offset_m: 0.0,
        heading: 0,
        camera_info: CameraInfo::from_pinhole(Header::new(stamp, "view_optical"), &pin),
        pose: (&bag_common::pose(0)).into(),
        image: Image {
            header: Header::new(stamp, "view_optical"),
            height: 4,
            width: 6,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 18,
            data: vec![100; 72],
        },
    }
}

fn bag_with(dir: &std::path::Path, name: &str, v: &EvalView) -> std::path::PathBuf {
    let p = dir.join(name);
    let mut w = SceneBagWriter::create(&p, &bag_common::scene_info(2, 1)).unwrap();
    w.write_eval_view(v).unwrap();
    w.finish().unwrap();
    p
}

#[test]
fn eval_views_must_match_their_camera_info_in_both_dimensions() {
    let dir = tempfile::tempdir().unwrap();
    let ok = read_eval_views(&bag_with(dir.path(), "ok.mcap", &view(6, 4))).unwrap();
    assert_eq!(ok.len(), 1);
    assert_eq!(
        (
            ok[0].image.width,
            ok[0].image.height,
            ok[0].camera.intrinsics.width
        ),
        (6, 4, 6)
    );
    for (name, w, h) in [("h.mcap", 6, 5), ("w.mcap", 7, 4), ("both.mcap", 8, 8)] {
        let err = read_eval_views(&bag_with(dir.path(), name, &view(w, h))).unwrap_err();
        assert!(
            matches!(err, ProtocolError::BadView { index: 0, .. }),
            "{name}: {err}"
        );
        let msg = err.to_string();
        assert!(
            msg.contains("6x4") && msg.contains(&format!("{w}x{h}")),
            "{name}: {msg}"
        );
    }
}

#[test]
fn ground_truth_depth_upper_bound_is_named_and_is_the_simulator_depth() {
    let dir = tempfile::tempdir().unwrap();
    let bag = eval_common::tiny_bag(dir.path(), "tiny.mcap", true);
    let mut cfg = eval_common::ci_config();
    cfg.methods = vec![MethodKind::NoBridge];
    cfg.settings = vec![Setting::Full];
    let run = |depth| {
        let mut c = cfg.clone();
        c.depth = depth;
        evaluate_scene(&bag, &c, None, &dir.path().join("out")).unwrap()
    };
    let gt = run(DepthChoice::UpperBound);
    assert!(gt.depth_upper_bound);
    assert!(
        gt.depth_provider.contains("UPPER BOUND"),
        "{}",
        gt.depth_provider
    );
    // training depth = the bag's range maps, so its error against them is ~0, far below
    // the stereo's
    let st = run(DepthChoice::Stereo);
    assert!(!st.depth_upper_bound && !st.depth_provider.contains("UPPER BOUND"));
    let (e_gt, e_st) = (
        gt.diagnostics["full"].depth_abs_rel,
        st.diagnostics["full"].depth_abs_rel,
    );
    assert!(
        (0.0..0.01).contains(&e_gt),
        "upper-bound depth AbsRel {e_gt}"
    );
    // (measured 2.52 since `1fa0a9e`, the far-range fill of columns with no matched
    // façade; < 2 before; δ < 1.25 below is the quality bound)
    assert!(
        e_st > 5.0 * e_gt.max(1e-3) && e_st < 6.0,
        "stereo AbsRel {e_st} vs {e_gt}"
    );
    let (d_gt, d_st) = (
        gt.diagnostics["full"].depth_delta1,
        st.diagnostics["full"].depth_delta1,
    );
    assert!(d_gt > 0.99 && d_gt <= 1.0, "upper-bound δ<1.25 {d_gt}");
    assert!(d_st > 0.2 && d_st < d_gt, "stereo δ<1.25 {d_st}");
    // the dynamic masks do not depend on the depth: the same IoU, a real overlap
    let (m_gt, m_st) = (
        gt.diagnostics["full"].mask_iou,
        st.diagnostics["full"].mask_iou,
    );
    assert_eq!(m_gt, m_st);
    assert!(m_gt > 0.05 && m_gt <= 1.0, "mask IoU {m_gt}");
    let md = stitch4d::eval::report::markdown_report(
        &stitch4d::eval::protocol::SuiteReport::new(vec![gt]),
        None,
    );
    assert!(md.contains("UPPER BOUND"), "{md}");
}

/// The contact sheet shows the first `sheet_views` views of every condition, in order.
#[test]
fn contact_sheet_rows_are_the_first_views_of_each_condition() {
    use glam::DVec3;
    use stitch4d::eval::protocol::{score_cells, Condition, EvalSample};
    use stitch4d::geometry::{Pinhole, PinholeCamera, Pose};
    use stitch4d::img::ImageF32;
    use stitch4d::method::{PerLocationRender, TrainedModel};
    use stitch4d::splat::{Appearance, Gaussians};
    let sample = |condition, grey: f32| EvalSample {
        condition,
        frame: 0,
        viewpoint: 0,
        segment: 0,
        heading: 0,
        offset_m: 0.0,
        camera: PinholeCamera {
            intrinsics: Pinhole::from_fov(8, 8, 90.0),
            pose: Pose::look_along(DVec3::new(0.0, 0.0, 2.0), DVec3::X),
        },
        image: ImageF32::from_vec(8, 8, 3, vec![grey; 192]).unwrap(),
        dynamic_mask: None,
    };
    let evals = vec![
        sample(Condition::Trajectory, 0.1),
        sample(Condition::Seen, 0.5),
        sample(Condition::Trajectory, 0.2),
        sample(Condition::Trajectory, 0.3),
        sample(Condition::Seen, 0.6),
        sample(Condition::Seen, 0.7),
    ];
    let model = TrainedModel::Joint(Gaussians::new(Appearance::Lite, false));
    let rows = |n| {
        score_cells(
            &model,
            PerLocationRender::Union,
            &evals,
            &[0],
            &[0.0],
            None,
            n,
            &stitch4d::gpu::BackendFactory::cpu(),
        )
        .unwrap()
        .1
        .iter()
        .map(|(_, gt)| gt.data[0])
        .collect::<Vec<f32>>()
    };
    assert_eq!(rows(2), vec![0.1, 0.2, 0.5, 0.6]);
    assert_eq!(rows(0), Vec::<f32>::new());
    assert_eq!(rows(9), vec![0.1, 0.2, 0.3, 0.5, 0.6, 0.7]);
}
