//! Owns the mirrors of the project package `stitch4d` (`msgs/msg/*.msg`, included verbatim
//! here so the `.msg` files stay the single source of truth): `SceneInfo`, `EvalView`,
//! `RenderRequest`, `RenderResult`, `ReconStatus`, the node-to-node frames `CameraFrame`,
//! `BridgeView`, `FrameSet`, `RigPlan`, `SynthesisSource`; the service `Render`
//! (`msgs/srv/Render.srv`: a `RenderRequest` in, a `RenderResult` out) and the service
//! `SynthesizeView` (`msgs/srv/SynthesizeView.srv`: endpoint frames in, a bridge out).

use super::builtin_interfaces::Time;
use super::geometry_msgs::Pose;
use super::ros_message;
use super::sensor_msgs::{CameraInfo, CompressedImage, Image};
use super::std_msgs::Header;

/// `msgs/msg/SceneInfo.msg`.
pub const SCENE_INFO_MSG: &str = include_str!("../../../../msgs/msg/SceneInfo.msg");
/// `msgs/msg/EvalView.msg`.
pub const EVAL_VIEW_MSG: &str = include_str!("../../../../msgs/msg/EvalView.msg");
/// `msgs/msg/RenderRequest.msg`.
pub const RENDER_REQUEST_MSG: &str = include_str!("../../../../msgs/msg/RenderRequest.msg");
/// `msgs/msg/RenderResult.msg`.
pub const RENDER_RESULT_MSG: &str = include_str!("../../../../msgs/msg/RenderResult.msg");
/// `msgs/msg/ReconStatus.msg`.
pub const RECON_STATUS_MSG: &str = include_str!("../../../../msgs/msg/ReconStatus.msg");
/// `msgs/msg/CameraFrame.msg`.
pub const CAMERA_FRAME_MSG: &str = include_str!("../../../../msgs/msg/CameraFrame.msg");
/// `msgs/msg/BridgeView.msg`.
pub const BRIDGE_VIEW_MSG: &str = include_str!("../../../../msgs/msg/BridgeView.msg");
/// `msgs/msg/FrameSet.msg`.
pub const FRAME_SET_MSG: &str = include_str!("../../../../msgs/msg/FrameSet.msg");
/// `msgs/msg/RigPlan.msg`.
pub const RIG_PLAN_MSG: &str = include_str!("../../../../msgs/msg/RigPlan.msg");
/// `msgs/srv/Render.srv`.
pub const RENDER_SRV: &str = include_str!("../../../../msgs/srv/Render.srv");
/// `msgs/msg/SynthesisSource.msg`.
pub const SYNTHESIS_SOURCE_MSG: &str = include_str!("../../../../msgs/msg/SynthesisSource.msg");
/// `msgs/srv/SynthesizeView.srv`.
pub const SYNTHESIZE_VIEW_SRV: &str = include_str!("../../../../msgs/srv/SynthesizeView.srv");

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

ros_message! {
    /// A render request (topic `/stitch4d/render_request`; `msgs/msg/RenderRequest.msg`).
    pub struct RenderRequest = "stitch4d/msg/RenderRequest" {
        /// Client-chosen id, echoed in the result.
        pub id: u64,
        /// Scene time to render (the cameras' clock).
        pub scene_time: Time,
        /// Camera-to-world pose, body convention (x forward, y left, z up).
        pub pose: Pose,
        /// [`RenderRequest::PROJECTION_PINHOLE`] or [`RenderRequest::PROJECTION_EQUIRECTANGULAR`].
        pub projection: u8,
        pub width: u32,
        pub height: u32,
        /// Pinhole intrinsics, ROS/OpenCV convention (pixel centres at integers).
        pub fx: f64,
        pub fy: f64,
        pub cx: f64,
        pub cy: f64,
        /// Also return depth (32FC1).
        pub want_depth: bool,
        /// Deadline from arrival to the start of the render (ms; 0 = node default).
        pub deadline_ms: u32,
        /// Reply encoding: `""`/`rgb8` raw in `image`, `jpeg`/`png` in `compressed_image`.
        pub image_format: String,
        /// JPEG quality 1–100 (0: the node's default).
        pub jpeg_quality: u8,
    }
}

impl RenderRequest {
    pub const PROJECTION_PINHOLE: u8 = 0;
    pub const PROJECTION_EQUIRECTANGULAR: u8 = 1;
}

ros_message! {
    /// The answer to a [`RenderRequest`] (topic `/stitch4d/render_result`).
    pub struct RenderResult = "stitch4d/msg/RenderResult" {
        /// The request's id.
        pub id: u64,
        /// One of the `STATUS_` constants.
        pub status: u8,
        /// Empty on success; otherwise what was wrong.
        pub message: String,
        /// `stamp`: the requested scene time; `frame_id`: `world`.
        pub header: Header,
        /// Optimisation step of the snapshot rendered.
        pub model_step: u64,
        /// Arrival to end of render (ms).
        pub latency_ms: f64,
        /// rgb8 render (empty unless OK).
        pub image: Image,
        /// 32FC1 depth in metres (empty unless requested and OK).
        pub depth: Image,
        /// Arrival to the start of the render (ms), part of `latency_ms`.
        pub waited_ms: f64,
        /// The render compressed as asked (`jpeg`/`png`; empty for raw replies).
        pub compressed_image: CompressedImage,
    }
}

impl RenderResult {
    pub const STATUS_OK: u8 = 0;
    pub const STATUS_INVALID_REQUEST: u8 = 1;
    pub const STATUS_NO_MODEL: u8 = 2;
    pub const STATUS_TIME_OUT_OF_RANGE: u8 = 3;
    pub const STATUS_DEADLINE_EXCEEDED: u8 = 4;
    pub const STATUS_BUSY: u8 = 5;
}

ros_message! {
    /// One camera's validated panorama and dynamic mask (ingest → bridge node).
    pub struct CameraFrame = "stitch4d/msg/CameraFrame" {
        /// `stamp`: capture time; `frame_id`: the camera's name.
        pub header: Header,
        pub camera: u32,
        pub pose: Pose,
        /// rgb8 equirectangular panorama.
        pub image: Image,
        /// mono8 mask, 255 = dynamic.
        pub mask: Image,
        /// Wall clock when ingest received the image / published the frame.
        pub received: Time,
        pub published: Time,
    }
}

ros_message! {
    /// One bridge panorama (MVBM) of a frame set.
    pub struct BridgeView = "stitch4d/msg/BridgeView" {
        pub header: Header,
        pub bridge: u32,
        pub camera_a: u32,
        pub camera_b: u32,
        pub fraction: f64,
        pub pose: Pose,
        /// rgb8 equirectangular panorama.
        pub image: Image,
        /// 32FC1 confidence in [0, 1].
        pub confidence: Image,
    }
}

ros_message! {
    /// One synchronised, prepared frame set (bridge → reconstruction node).
    pub struct FrameSet = "stitch4d/msg/FrameSet" {
        pub header: Header,
        pub index: u64,
        pub rig_poses: Vec<Pose>,
        pub frames: Vec<CameraFrame>,
        /// 32FC1 range maps (m), in `frames` order.
        pub depth: Vec<Image>,
        /// 32FC1 depth confidences, in `frames` order.
        pub depth_confidence: Vec<Image>,
        pub bridges: Vec<BridgeView>,
        /// Wall clock when the bridge node published the set.
        pub published: Time,
        pub static_scene: u64,
        pub static_age_s: f64,
        pub skipped_busy: u64,
        pub skipped_warmup: u64,
    }
}

ros_message! {
    /// The rig as the bridge node planned it (bridge → reconstruction node, latched;
    /// `msgs/msg/RigPlan.msg`): the i-th entry of each `bridge_*` array is bridge i.
    pub struct RigPlan = "stitch4d/msg/RigPlan" {
        pub header: Header,
        pub poses: Vec<Pose>,
        pub erp_width: u32,
        pub erp_height: u32,
        /// Metres above the ground; 0 = unknown.
        pub camera_height_m: f64,
        pub bridge_segment: Vec<u32>,
        pub bridge_index: Vec<u32>,
        pub bridge_camera_a: Vec<u32>,
        pub bridge_camera_b: Vec<u32>,
        pub bridge_fraction: Vec<f64>,
        pub bridge_poses: Vec<Pose>,
    }
}

ros_message! {
    /// State of the reconstruction node (topic `/stitch4d/status`).
    pub struct ReconStatus = "stitch4d/msg/ReconStatus" {
        /// `stamp`: wall time of the report; `frame_id`: `world`.
        pub header: Header,
        pub step: u64,
        pub gaussians: u32,
        pub loss: f64,
        pub frames_in_window: u32,
        pub window_start: Time,
        pub window_end: Time,
        pub step_ms: f64,
        pub latency_ms: f64,
        pub frames_received: u64,
        pub frames_dropped: u64,
        pub renders_ok: u64,
        pub renders_failed: u64,
        pub ingest_p50_ms: f64,
        pub ingest_p99_ms: f64,
        pub bridge_p50_ms: f64,
        pub bridge_p99_ms: f64,
        pub model_p50_ms: f64,
        pub model_p99_ms: f64,
        pub render_p50_ms: f64,
        pub render_p99_ms: f64,
        pub skipped_bridge_busy: u64,
        pub skipped_bridge_warmup: u64,
        pub skipped_admission: u64,
        pub skipped_recon_busy: u64,
        pub static_scene: u64,
        pub static_age_s: f64,
        pub frames_trained: u64,
    }
}

ros_message! {
    /// Request half of `stitch4d/srv/Render` (DDS `stitch4d::srv::dds_::Render_Request_`).
    pub struct RenderServiceRequest = "stitch4d/srv/Render_Request" {
        pub request: RenderRequest,
    }
}

ros_message! {
    /// Response half of `stitch4d/srv/Render` (DDS `stitch4d::srv::dds_::Render_Response_`).
    pub struct RenderServiceResponse = "stitch4d/srv/Render_Response" {
        pub result: RenderResult,
    }
}

ros_message! {
    /// One endpoint frame of a [`SynthesizeViewRequest`].
    pub struct SynthesisSource = "stitch4d/msg/SynthesisSource" {
        /// Camera-to-world body pose.
        pub pose: Pose,
        /// rgb8 panorama.
        pub image: Image,
        /// 32FC1 range (m), NaN = sky.
        pub range: Image,
        /// mono8, 255 = dynamic; 0 x 0 when none.
        pub dynamic_mask: Image,
        /// 32FC1 in [0, 1]; 0 x 0 when none.
        pub depth_confidence: Image,
    }
}

ros_message! {
    /// Request half of `stitch4d/srv/SynthesizeView` (DDS
    /// `stitch4d::srv::dds_::SynthesizeView_Request_`).
    pub struct SynthesizeViewRequest = "stitch4d/srv/SynthesizeView_Request" {
        /// Seconds since the bridge node's first set.
        pub time: f64,
        /// Camera-to-world pose of the bridge.
        pub target: Pose,
        pub width: u32,
        pub height: u32,
        pub sources: Vec<SynthesisSource>,
    }
}

ros_message! {
    /// Response half of `stitch4d/srv/SynthesizeView`.
    pub struct SynthesizeViewResponse = "stitch4d/srv/SynthesizeView_Response" {
        /// One of the `STATUS_` constants.
        pub status: u8,
        /// Empty on success; otherwise what was wrong.
        pub message: String,
        /// rgb8 panorama (empty unless OK).
        pub image: Image,
        /// 32FC1 confidence in [0, 1].
        pub confidence: Image,
    }
}

impl SynthesizeViewResponse {
    pub const STATUS_OK: u8 = 0;
    pub const STATUS_INVALID_REQUEST: u8 = 1;
    pub const STATUS_FAILED: u8 = 2;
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
    fn render_types_follow_the_msg_files_and_round_trip() {
        let names = |ty, text| -> Vec<String> {
            parse_msg(ty, text)
                .unwrap()
                .iter()
                .filter(|l| !l.text.contains('='))
                .map(|l| l.text.split(' ').nth(1).unwrap().to_string())
                .collect()
        };
        assert_eq!(
            names(RenderRequest::TYPE, RENDER_REQUEST_MSG),
            [
                "id",
                "scene_time",
                "pose",
                "projection",
                "width",
                "height",
                "fx",
                "fy",
                "cx",
                "cy",
                "want_depth",
                "deadline_ms",
                "image_format",
                "jpeg_quality"
            ]
        );
        assert_eq!(
            names(RenderResult::TYPE, RENDER_RESULT_MSG),
            [
                "id",
                "status",
                "message",
                "header",
                "model_step",
                "latency_ms",
                "image",
                "depth",
                "waited_ms",
                "compressed_image"
            ]
        );
        assert_eq!(
            names(RigPlan::TYPE, RIG_PLAN_MSG),
            [
                "header",
                "poses",
                "erp_width",
                "erp_height",
                "camera_height_m",
                "bridge_segment",
                "bridge_index",
                "bridge_camera_a",
                "bridge_camera_b",
                "bridge_fraction",
                "bridge_poses"
            ]
        );
        assert_eq!(
            names(ReconStatus::TYPE, RECON_STATUS_MSG),
            [
                "header",
                "step",
                "gaussians",
                "loss",
                "frames_in_window",
                "window_start",
                "window_end",
                "step_ms",
                "latency_ms",
                "frames_received",
                "frames_dropped",
                "renders_ok",
                "renders_failed",
                "ingest_p50_ms",
                "ingest_p99_ms",
                "bridge_p50_ms",
                "bridge_p99_ms",
                "model_p50_ms",
                "model_p99_ms",
                "render_p50_ms",
                "render_p99_ms",
                "skipped_bridge_busy",
                "skipped_bridge_warmup",
                "skipped_admission",
                "skipped_recon_busy",
                "static_scene",
                "static_age_s",
                "frames_trained"
            ]
        );
        // The constants in the .msg files are the ones the code uses.
        let consts = |text: &str| -> Vec<(String, u8)> {
            text.lines()
                .filter_map(|l| l.strip_prefix("uint8 "))
                .filter_map(|l| l.split_once('='))
                .map(|(n, v)| (n.to_string(), v.trim().parse().unwrap()))
                .collect()
        };
        assert_eq!(
            consts(RENDER_REQUEST_MSG),
            [
                (
                    "PROJECTION_PINHOLE".to_string(),
                    RenderRequest::PROJECTION_PINHOLE
                ),
                (
                    "PROJECTION_EQUIRECTANGULAR".to_string(),
                    RenderRequest::PROJECTION_EQUIRECTANGULAR
                )
            ]
        );
        let statuses: Vec<u8> = consts(RENDER_RESULT_MSG).iter().map(|c| c.1).collect();
        assert_eq!(
            statuses,
            [
                RenderResult::STATUS_OK,
                RenderResult::STATUS_INVALID_REQUEST,
                RenderResult::STATUS_NO_MODEL,
                RenderResult::STATUS_TIME_OUT_OF_RANGE,
                RenderResult::STATUS_DEADLINE_EXCEEDED,
                RenderResult::STATUS_BUSY
            ]
        );
        assert!(RENDER_SRV.contains("RenderRequest request\n---\nRenderResult result"));
        let req = RenderRequest {
            id: 7,
            scene_time: Time { sec: 3, nanosec: 5 },
            projection: RenderRequest::PROJECTION_EQUIRECTANGULAR,
            width: 64,
            height: 32,
            want_depth: true,
            ..Default::default()
        };
        assert_eq!(RenderRequest::decode(&req.encode()).unwrap(), req);
        let res = RenderResult {
            id: 7,
            status: RenderResult::STATUS_BUSY,
            message: "queue full".into(),
            latency_ms: 1.5,
            ..Default::default()
        };
        assert_eq!(RenderResult::decode(&res.encode()).unwrap(), res);
        // A one-field service struct has exactly its field's bytes.
        let wrapped = RenderServiceResponse {
            result: res.clone(),
        };
        assert_eq!(wrapped.encode(), res.encode());
    }

    #[test]
    fn synthesis_types_follow_their_files_and_round_trip() {
        let fields = |text: &str| -> Vec<String> {
            text.lines()
                .map(|l| l.trim())
                .filter(|l| !l.is_empty() && !l.starts_with('#') && !l.contains('='))
                .map(|l| l.split(' ').nth(1).unwrap_or(l).to_string())
                .collect()
        };
        assert_eq!(
            fields(SYNTHESIS_SOURCE_MSG),
            ["pose", "image", "range", "dynamic_mask", "depth_confidence"]
        );
        let (req, res) = SYNTHESIZE_VIEW_SRV.split_once("\n---\n").unwrap();
        assert_eq!(
            fields(req),
            ["time", "target", "width", "height", "sources"]
        );
        assert_eq!(fields(res), ["status", "message", "image", "confidence"]);
        let consts: Vec<u8> = res
            .lines()
            .filter_map(|l| l.strip_prefix("uint8 STATUS_"))
            .map(|l| l.split_once('=').unwrap().1.trim().parse().unwrap())
            .collect();
        assert_eq!(
            consts,
            [
                SynthesizeViewResponse::STATUS_OK,
                SynthesizeViewResponse::STATUS_INVALID_REQUEST,
                SynthesizeViewResponse::STATUS_FAILED
            ]
        );
        let r = SynthesizeViewRequest {
            time: 1.5,
            width: 8,
            height: 4,
            sources: vec![SynthesisSource::default(); 2],
            ..Default::default()
        };
        assert_eq!(SynthesizeViewRequest::decode(&r.encode()).unwrap(), r);
        let a = SynthesizeViewResponse {
            status: SynthesizeViewResponse::STATUS_FAILED,
            message: "out of memory".into(),
            ..Default::default()
        };
        assert_eq!(SynthesizeViewResponse::decode(&a.encode()).unwrap(), a);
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
