//! Owns the conversion between a bridge synthesis ([`BridgeRequest`] → [`BridgeView`]) and
//! the service `stitch4d/srv/SynthesizeView`, both ways: what the bridge node sends to a
//! remote view model and what it accepts back. Decoding checks what a peer could get wrong
//! (status, encodings, sizes, confidences outside [0, 1], poses) and names it.

use super::frame_msgs::enc;
use crate::bridge::{BridgeRequest, BridgeSource, BridgeView};
use crate::geometry::Erp;
use crate::img::ImageF32;
use crate::msgs::convert::{float_image, mask_image, rgb8_image};
use crate::msgs::geometry_msgs::Pose as PoseMsg;
use crate::msgs::sensor_msgs::Image;
use crate::msgs::std_msgs::Header;
use crate::msgs::stitch4d::{SynthesisSource, SynthesizeViewRequest, SynthesizeViewResponse};

fn world() -> Header {
    Header::new(0, "world")
}

/// Decodes `img` with one of `encodings` ([`super::frame_msgs`]'s rule), of exactly `w`×`h`.
fn dec(
    what: &str,
    img: &Image,
    encodings: &[&str],
    w: usize,
    h: usize,
) -> Result<ImageF32, String> {
    let out = super::frame_msgs::dec(what, img, encodings)?;
    if (out.width, out.height) != (w, h) {
        return Err(format!(
            "{what}: {}x{}, expected {w}x{h}",
            out.width, out.height
        ));
    }
    Ok(out)
}

/// An optional image: 0 × 0 means none.
fn dec_opt(
    what: &str,
    img: &Image,
    encodings: &[&str],
    w: usize,
    h: usize,
) -> Result<Option<ImageF32>, String> {
    if img.width == 0 && img.height == 0 && img.data.is_empty() {
        return Ok(None);
    }
    dec(what, img, encodings, w, h).map(Some)
}

/// Checks every value of `img` is finite and in [0, 1].
fn unit_range(what: &str, img: &ImageF32) -> Result<(), String> {
    match img
        .data
        .iter()
        .position(|v| !(v.is_finite() && (0.0..=1.0).contains(v)))
    {
        Some(k) => Err(format!(
            "{what}: value {} at pixel {} is outside [0, 1]",
            img.data[k],
            k / img.channels.max(1)
        )),
        None => Ok(()),
    }
}

/// The service request of a synthesis.
pub fn synthesis_request_msg(req: &BridgeRequest) -> Result<SynthesizeViewRequest, String> {
    let mut sources = Vec::with_capacity(req.sources.len());
    for (i, s) in req.sources.iter().enumerate() {
        let what = |f: &str| format!("source {i} {f}");
        sources.push(SynthesisSource {
            pose: PoseMsg::from(&s.pose),
            image: enc(&what("image"), rgb8_image(world(), &s.image))?,
            range: enc(&what("range"), float_image(world(), &s.range))?,
            dynamic_mask: match &s.dynamic_mask {
                Some(m) => enc(&what("dynamic mask"), mask_image(world(), m))?,
                None => Image::default(),
            },
            depth_confidence: match &s.depth_confidence {
                Some(c) => enc(&what("depth confidence"), float_image(world(), c))?,
                None => Image::default(),
            },
        });
    }
    Ok(SynthesizeViewRequest {
        time: req.time,
        target: PoseMsg::from(&req.target),
        width: req.erp.width as u32,
        height: req.erp.height as u32,
        sources,
    })
}

/// A synthesis from its service request (what a server in Rust decodes).
pub fn synthesis_request_from_msg(msg: &SynthesizeViewRequest) -> Result<BridgeRequest, String> {
    if !msg.time.is_finite() {
        return Err(format!("time {} is not finite", msg.time));
    }
    let (w, h) = (msg.width as usize, msg.height as usize);
    if w == 0 || w != 2 * h {
        return Err(format!("output {w}x{h} is not a 2:1 panorama"));
    }
    if msg.sources.is_empty() {
        return Err("no source frames".into());
    }
    let target = msg
        .target
        .to_pose()
        .map_err(|e| format!("target pose: {e}"))?;
    let mut sources = Vec::with_capacity(msg.sources.len());
    for (i, s) in msg.sources.iter().enumerate() {
        let what = |f: &str| format!("source {i} {f}");
        let (sw, sh) = (s.image.width as usize, s.image.height as usize);
        let image = dec(&what("image"), &s.image, &["rgb8"], sw, sh)?;
        sources.push(BridgeSource {
            pose: s
                .pose
                .to_pose()
                .map_err(|e| format!("{}: {e}", what("pose")))?,
            image,
            range: dec(&what("range"), &s.range, &["32FC1"], sw, sh)?,
            dynamic_mask: dec_opt(&what("dynamic mask"), &s.dynamic_mask, &["mono8"], sw, sh)?,
            depth_confidence: dec_opt(
                &what("depth confidence"),
                &s.depth_confidence,
                &["32FC1"],
                sw,
                sh,
            )?,
        });
    }
    Ok(BridgeRequest {
        target,
        time: msg.time,
        erp: Erp::new(w, h),
        sources,
    })
}

/// The service response carrying `view`.
pub fn synthesis_response_msg(view: &BridgeView) -> Result<SynthesizeViewResponse, String> {
    Ok(SynthesizeViewResponse {
        status: SynthesizeViewResponse::STATUS_OK,
        message: String::new(),
        image: enc("image", rgb8_image(world(), &view.image))?,
        confidence: enc("confidence", float_image(world(), &view.confidence))?,
    })
}

/// The bridge panorama of a response to a request for `erp`: the status must be OK, the
/// image rgb8 and the confidence 32FC1 in [0, 1], both of the requested size.
pub fn bridge_view_from_response(
    resp: &SynthesizeViewResponse,
    erp: Erp,
) -> Result<BridgeView, String> {
    if resp.status != SynthesizeViewResponse::STATUS_OK {
        return Err(format!(
            "refused (status {}): {}",
            resp.status,
            if resp.message.is_empty() {
                "no message"
            } else {
                &resp.message
            }
        ));
    }
    let (w, h) = (erp.width, erp.height);
    let image = dec("image", &resp.image, &["rgb8"], w, h)?;
    let confidence = dec("confidence", &resp.confidence, &["32FC1"], w, h)?;
    unit_range("confidence", &confidence)?;
    Ok(BridgeView { image, confidence })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose;
    use crate::msgs::RosMessage;
    use glam::{DQuat, DVec3};

    fn img(w: usize, h: usize, c: usize, f: impl Fn(usize) -> f32) -> ImageF32 {
        let mut i = ImageF32::new(w, h, c);
        for (k, v) in i.data.iter_mut().enumerate() {
            *v = f(k);
        }
        i
    }

    fn q(v: f32) -> f32 {
        (v * 255.0).round() / 255.0
    }

    fn request() -> BridgeRequest {
        let src = |x: f64, mask: bool| BridgeSource {
            pose: Pose::new(DQuat::from_rotation_z(0.2), DVec3::new(x, 0.0, 2.5)),
            image: img(8, 4, 3, |k| q((k % 9) as f32 / 9.0)),
            range: img(8, 4, 1, |k| if k == 3 { f32::NAN } else { 1.0 + k as f32 }),
            dynamic_mask: mask.then(|| img(8, 4, 1, |k| (k % 4 == 0) as u8 as f32)),
            depth_confidence: mask.then(|| img(8, 4, 1, |k| k as f32 / 31.0)),
        };
        BridgeRequest {
            target: Pose::new(DQuat::IDENTITY, DVec3::new(4.5, 0.0, 2.5)),
            time: 0.7,
            erp: Erp::new(16, 8),
            sources: vec![src(0.0, true), src(10.0, false)],
        }
    }

    #[test]
    fn a_request_survives_its_message_exactly() {
        let r = request();
        let msg = synthesis_request_msg(&r).unwrap();
        assert_eq!((msg.width, msg.height, msg.sources.len()), (16, 8, 2));
        assert_eq!(msg.sources[1].dynamic_mask.width, 0, "no mask: 0 x 0");
        let wire = SynthesizeViewRequest::decode(&msg.encode()).unwrap();
        let back = synthesis_request_from_msg(&wire).unwrap();
        assert_eq!(back.erp, r.erp);
        assert_eq!(back.time, 0.7);
        assert!((back.target.translation - r.target.translation).length() < 1e-12);
        for (a, b) in back.sources.iter().zip(&r.sources) {
            assert_eq!(a.image.data, b.image.data, "rgb8 values are exact");
            assert!(a
                .range
                .data
                .iter()
                .zip(&b.range.data)
                .all(|(x, y)| x == y || (x.is_nan() && y.is_nan())));
            assert_eq!(
                a.dynamic_mask.as_ref().map(|m| &m.data),
                b.dynamic_mask.as_ref().map(|m| &m.data)
            );
            assert_eq!(
                a.depth_confidence.as_ref().map(|m| &m.data),
                b.depth_confidence.as_ref().map(|m| &m.data)
            );
            assert!((a.pose.rotation.dot(b.pose.rotation)).abs() > 1.0 - 1e-12);
        }
    }

    /// Images go out in the world frame; an optional image is absent only when it is
    /// 0 × 0 with no data: one side 0, or bytes without a size, is malformed.
    #[test]
    fn images_are_in_the_world_frame_and_only_an_empty_one_is_absent() {
        let msg = synthesis_request_msg(&request()).unwrap();
        assert_eq!(msg.sources[0].image.header.frame_id, "world");
        assert_eq!(msg.sources[0].range.header.frame_id, "world");
        let none = Image::default();
        assert!(dec_opt("m", &none, &["mono8"], 16, 8).unwrap().is_none());
        for (w, h, data) in [(0, 8, vec![]), (16, 0, vec![]), (0, 0, vec![1u8; 4])] {
            let odd = Image {
                width: w,
                height: h,
                data,
                ..Image::default()
            };
            assert!(
                dec_opt("m", &odd, &["mono8"], 16, 8).is_err(),
                "{w}x{h} with {} bytes",
                odd.data.len()
            );
        }
    }

    #[test]
    fn bad_requests_are_refused_by_name() {
        let good = synthesis_request_msg(&request()).unwrap();
        let check = |f: &dyn Fn(&mut SynthesizeViewRequest), want: &str| {
            let mut bad = good.clone();
            f(&mut bad);
            let e = synthesis_request_from_msg(&bad).unwrap_err();
            assert!(e.contains(want), "{e} (wanted {want})");
        };
        check(&|m| m.time = f64::NAN, "time");
        check(&|m| m.height = 9, "2:1");
        check(&|m| m.sources.clear(), "no source");
        check(&|m| m.target.orientation.w = f64::NAN, "target pose");
        check(
            &|m| m.sources[1].pose.position.x = f64::INFINITY,
            "source 1 pose",
        );
        check(
            &|m| m.sources[0].image.encoding = "bgr8".into(),
            "source 0 image",
        );
        check(
            &|m| m.sources[0].range.encoding = "mono8".into(),
            "source 0 range",
        );
        check(
            &|m| {
                let r = &mut m.sources[1].range;
                r.width = 4;
                r.step = 16;
                r.data.truncate(64);
            },
            "source 1 range: 4x4, expected 8x4",
        );
        check(
            &|m| m.sources[0].dynamic_mask.data.truncate(5),
            "source 0 dynamic mask",
        );
    }

    #[test]
    fn responses_are_checked_against_the_request() {
        let erp = Erp::new(8, 4);
        let view = BridgeView {
            image: img(8, 4, 3, |k| q((k % 5) as f32 / 5.0)),
            confidence: img(8, 4, 1, |k| k as f32 / 31.0),
        };
        let ok = synthesis_response_msg(&view).unwrap();
        let wire = SynthesizeViewResponse::decode(&ok.encode()).unwrap();
        let back = bridge_view_from_response(&wire, erp).unwrap();
        assert_eq!(back.image.data, view.image.data);
        assert_eq!(back.confidence.data, view.confidence.data);
        let check = |f: &dyn Fn(&mut SynthesizeViewResponse), want: &str| {
            let mut bad = ok.clone();
            f(&mut bad);
            let e = bridge_view_from_response(&bad, erp).unwrap_err();
            assert!(e.contains(want), "{e} (wanted {want})");
        };
        check(
            &|r| {
                r.status = SynthesizeViewResponse::STATUS_FAILED;
                r.message = "model warming up".into();
            },
            "refused (status 2): model warming up",
        );
        check(
            &|r| r.status = SynthesizeViewResponse::STATUS_INVALID_REQUEST,
            "no message",
        );
        check(&|r| r.image.encoding = "mono8".into(), "image: encoding");
        check(
            &|r| r.confidence.encoding = "rgb8".into(),
            "confidence: encoding",
        );
        let mut small = view.clone();
        small.confidence = img(4, 2, 1, |_| 0.5);
        let e =
            bridge_view_from_response(&synthesis_response_msg(&small).unwrap(), erp).unwrap_err();
        assert!(e.contains("confidence: 4x2, expected 8x4"), "{e}");
        for (v, name) in [(f32::NAN, "NaN"), (1.5, "1.5"), (-0.1, "-0.1")] {
            let mut bad = view.clone();
            bad.confidence.data[6] = v;
            let e =
                bridge_view_from_response(&synthesis_response_msg(&bad).unwrap(), erp).unwrap_err();
            assert!(e.contains(name) && e.contains("pixel 6"), "{e}");
        }
    }
}
