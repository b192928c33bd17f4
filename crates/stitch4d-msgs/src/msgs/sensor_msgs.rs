//! Owns the mirror of ROS package `sensor_msgs`: `Image`, `CompressedImage`, `CameraInfo`,
//! `RegionOfInterest`, `PointField`, `PointCloud2`. Pixel conversion to [`ImageF32`](crate::img::ImageF32) lives in
//! [`convert`](super::convert).

use super::ros_message;
use super::std_msgs::Header;

pub const IMAGE_MSG: &str = "std_msgs/Header header\nuint32 height\nuint32 width\n\
string encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n";
pub const COMPRESSED_IMAGE_MSG: &str = "std_msgs/Header header\nstring format\nuint8[] data\n";
pub const REGION_OF_INTEREST_MSG: &str =
    "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n";
pub const CAMERA_INFO_MSG: &str = "std_msgs/Header header\nuint32 height\nuint32 width\n\
string distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\n\
uint32 binning_x\nuint32 binning_y\nRegionOfInterest roi\n";

pub const POINT_FIELD_MSG: &str = "uint8 INT8    = 1\nuint8 UINT8   = 2\nuint8 INT16   = 3\n\
uint8 UINT16  = 4\nuint8 INT32   = 5\nuint8 UINT32  = 6\nuint8 FLOAT32 = 7\nuint8 FLOAT64 = 8\n\
string name\nuint32 offset\nuint8 datatype\nuint32 count\n";
pub const POINT_CLOUD2_MSG: &str = "std_msgs/Header header\nuint32 height\nuint32 width\n\
PointField[] fields\nbool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\n\
bool is_dense\n";

ros_message! {
    /// One field of a `PointCloud2` point.
    pub struct PointField = "sensor_msgs/msg/PointField" {
        pub name: String,
        /// Byte offset within a point.
        pub offset: u32,
        /// [`PointField::FLOAT32`] etc.
        pub datatype: u8,
        /// Elements in the field.
        pub count: u32,
    }
}

impl PointField {
    pub const FLOAT32: u8 = 7;
}

ros_message! {
    /// A point cloud (here: the model's Gaussian centres for rviz / Foxglove).
    pub struct PointCloud2 = "sensor_msgs/msg/PointCloud2" {
        pub header: Header,
        pub height: u32,
        pub width: u32,
        pub fields: Vec<PointField>,
        pub is_bigendian: bool,
        pub point_step: u32,
        pub row_step: u32,
        pub data: Vec<u8>,
        pub is_dense: bool,
    }
}

ros_message! {
    /// An uncompressed image; pixel (0, 0) is the top-left corner.
    pub struct Image = "sensor_msgs/msg/Image" {
        /// `stamp`: acquisition time of the image; `frame_id`: the camera's optical frame.
        pub header: Header,
        /// Number of rows.
        pub height: u32,
        /// Number of columns.
        pub width: u32,
        /// Pixel encoding: channel meaning, order and size (`rgb8`, `bgr8`, `mono8`, `32FC1`…).
        pub encoding: String,
        /// Whether multi-byte samples are big-endian.
        pub is_bigendian: u8,
        /// Full row length in bytes (≥ width × bytes per pixel; rows may be padded).
        pub step: u32,
        /// The pixels, `step × height` bytes.
        pub data: Vec<u8>,
    }
}

ros_message! {
    /// A compressed image (image_transport `compressed`).
    pub struct CompressedImage = "sensor_msgs/msg/CompressedImage" {
        /// `stamp`: acquisition time; `frame_id`: the camera's optical frame.
        pub header: Header,
        /// Compression: `jpeg` or `png`, optionally prefixed by the original encoding, e.g.
        /// `rgb8; jpeg compressed bgr8`.
        pub format: String,
        /// The compressed file bytes.
        pub data: Vec<u8>,
    }
}

ros_message! {
    /// A sub-window of the full image (all zeros = the full resolution).
    pub struct RegionOfInterest = "sensor_msgs/msg/RegionOfInterest" {
        /// Leftmost pixel of the ROI (0 if it includes the left edge).
        pub x_offset: u32,
        /// Topmost pixel of the ROI (0 if it includes the top edge).
        pub y_offset: u32,
        /// Height of the ROI in pixels.
        pub height: u32,
        /// Width of the ROI in pixels.
        pub width: u32,
        /// Whether a different rectification should be computed for this ROI.
        pub do_rectify: bool,
    }
}

ros_message! {
    /// Meta information of a pinhole camera: calibration, distortion, projection.
    pub struct CameraInfo = "sensor_msgs/msg/CameraInfo" {
        /// `frame_id`: the camera's optical frame (x right, y down, z forward).
        pub header: Header,
        /// Image height the camera was calibrated at.
        pub height: u32,
        /// Image width the camera was calibrated at.
        pub width: u32,
        /// Distortion model name (`plumb_bob`, `rational_polynomial`, …).
        pub distortion_model: String,
        /// Distortion parameters; their count depends on the model.
        pub d: Vec<f64>,
        /// Intrinsic matrix K, row-major 3×3 ([fx 0 cx; 0 fy cy; 0 0 1]).
        pub k: [f64; 9],
        /// Rectification rotation, row-major 3×3 (identity for monocular cameras).
        pub r: [f64; 9],
        /// Projection matrix P, row-major 3×4 ([fx' 0 cx' Tx; 0 fy' cy' Ty; 0 0 1 0]).
        pub p: [f64; 12],
        /// Horizontal binning (0 or 1 = none).
        pub binning_x: u32,
        /// Vertical binning (0 or 1 = none).
        pub binning_y: u32,
        /// Region of interest (all zeros = full image).
        pub roi: RegionOfInterest,
    }
}

impl CameraInfo {
    /// Camera info of an undistorted pinhole camera (`plumb_bob` with zero coefficients).
    pub fn from_pinhole(header: Header, cam: &crate::geometry::Pinhole) -> Self {
        let k = cam.k_ros();
        let p = [
            k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0,
        ];
        Self {
            header,
            height: cam.height as u32,
            width: cam.width as u32,
            distortion_model: "plumb_bob".into(),
            d: vec![0.0; 5],
            k,
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p,
            binning_x: 0,
            binning_y: 0,
            roi: RegionOfInterest::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::RosMessage;

    #[test]
    fn image_offsets_match_the_note() {
        // ros2.md §2: frame_id "cam0", encoding "rgb8": height @20, width @24, encoding @28,
        // is_bigendian @37, step @40, data length @44, data @48 (body offsets).
        let m = Image {
            header: Header::new(1, "cam0"),
            height: 2,
            width: 3,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 9,
            data: (0..18).collect(),
        };
        let b = m.encode();
        let body = &b[4..];
        assert_eq!(u32::from_le_bytes(body[20..24].try_into().unwrap()), 2);
        assert_eq!(u32::from_le_bytes(body[24..28].try_into().unwrap()), 3);
        assert_eq!(u32::from_le_bytes(body[28..32].try_into().unwrap()), 5);
        assert_eq!(&body[32..37], b"rgb8\0");
        assert_eq!(body[37], 0);
        assert_eq!(u32::from_le_bytes(body[40..44].try_into().unwrap()), 9);
        assert_eq!(u32::from_le_bytes(body[44..48].try_into().unwrap()), 18);
        assert_eq!(&body[48..], &m.data[..]);
        assert_eq!(Image::decode(&b).unwrap(), m);
        let e = Image::decode(&b[..b.len() - 1]).unwrap_err();
        assert!(e.to_string().contains("sensor_msgs/msg/Image.data"), "{e}");
    }

    #[test]
    fn camera_info_round_trip() {
        let pin = crate::geometry::Pinhole::from_fov(64, 48, 90.0);
        let m = CameraInfo::from_pinhole(Header::new(7, "cam1_optical"), &pin);
        assert_eq!(CameraInfo::decode(&m.encode()).unwrap(), m);
    }
}
