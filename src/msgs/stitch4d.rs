//! Owns the mirrors of the project package `stitch4d` (`msgs/msg/*.msg`, included verbatim
//! here so the `.msg` files stay the single source of truth): `SceneInfo`, `EvalView`.

use super::geometry_msgs::Pose;
use super::ros_message;
use super::sensor_msgs::{CameraInfo, Image};
use super::std_msgs::Header;

/// `msgs/msg/SceneInfo.msg`.
pub const SCENE_INFO_MSG: &str = include_str!("../../msgs/msg/SceneInfo.msg");
/// `msgs/msg/EvalView.msg`.
pub const EVAL_VIEW_MSG: &str = include_str!("../../msgs/msg/EvalView.msg");

ros_message! {
    /// Describes one scene bag (topic `/scene/info`, published once, transient-local).
    pub struct SceneInfo = "stitch4d/msg/SceneInfo" {
        /// Name of the urban area (e.g. `intersection`).
        pub area: String,
        /// Seed of the procedural scene generator (0 for recorded bags).
        pub seed: u64,
        /// Number of 360° cameras (`cam0` … `cam{n-1}`).
        pub num_cameras: u32,
        /// Camera names in index order.
        pub camera_names: Vec<String>,
        /// Distance between neighbouring cameras (m).
        pub spacing_m: f64,
        /// Camera height above ground (m).
        pub camera_height_m: f64,
        /// Frame rate (Hz).
        pub fps: f64,
        /// Frames per camera.
        pub frames: u32,
        /// ERP width (px), 2 × `erp_height`.
        pub erp_width: u32,
        /// ERP height (px).
        pub erp_height: u32,
        /// Camera body poses, camera-to-world, in index order.
        pub camera_poses: Vec<Pose>,
    }
}

ros_message! {
    /// One held-out evaluation view (topic `/eval/views`). Evaluation only.
    pub struct EvalView = "stitch4d/msg/EvalView" {
        /// `stamp`: scene time of the view; `frame_id`: `world`.
        pub header: Header,
        /// `trajectory` (virtual viewpoints between cameras) or `seen` (input cameras at
        /// held-out frames).
        pub condition: String,
        /// Frame index within the scene.
        pub frame: u32,
        /// Viewpoint index along the trajectory, or camera index for `seen`.
        pub viewpoint: u32,
        /// Camera-to-camera segment index.
        pub segment: u32,
        /// Distance from the segment start (m).
        pub offset_m: f64,
        /// Heading index (direction of the 120-view set).
        pub heading: u32,
        /// Pinhole intrinsics of the view.
        pub camera_info: CameraInfo,
        /// Body frame camera-to-world pose.
        pub pose: Pose,
        /// Ground-truth rgb8 image.
        pub image: Image,
    }
}

/// Value of [`EvalView::condition`] for trajectory-interpolation views.
pub const CONDITION_TRAJECTORY: &str = "trajectory";
/// Value of [`EvalView::condition`] for seen-camera held-out views.
pub const CONDITION_SEEN: &str = "seen";

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::msgdef::parse_msg;
    use crate::msgs::RosMessage;

    #[test]
    fn struct_fields_follow_the_msg_files() {
        let names = |ty, text| -> Vec<String> {
            parse_msg(ty, text)
                .unwrap()
                .iter()
                .map(|l| l.text.split(' ').nth(1).unwrap().to_string())
                .collect()
        };
        assert_eq!(
            names(SceneInfo::TYPE, SCENE_INFO_MSG),
            [
                "area",
                "seed",
                "num_cameras",
                "camera_names",
                "spacing_m",
                "camera_height_m",
                "fps",
                "frames",
                "erp_width",
                "erp_height",
                "camera_poses"
            ]
        );
        assert_eq!(
            names(EvalView::TYPE, EVAL_VIEW_MSG),
            [
                "header",
                "condition",
                "frame",
                "viewpoint",
                "segment",
                "offset_m",
                "heading",
                "camera_info",
                "pose",
                "image"
            ]
        );
    }

    #[test]
    fn scene_info_round_trip() {
        let s = SceneInfo {
            area: "intersection".into(),
            seed: 42,
            num_cameras: 2,
            camera_names: vec!["cam0".into(), "cam1".into()],
            spacing_m: 10.0,
            camera_height_m: 2.5,
            fps: 10.0,
            frames: 10,
            erp_width: 64,
            erp_height: 32,
            camera_poses: vec![Pose::default(); 2],
        };
        assert_eq!(SceneInfo::decode(&s.encode()).unwrap(), s);
    }
}
