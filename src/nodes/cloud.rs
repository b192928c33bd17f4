//! The model's Gaussians as a `sensor_msgs/PointCloud2` (for rviz and Foxglove): each
//! Gaussian evaluated at the snapshot's newest frame time (`train::ply::baked_at`, the
//! evaluation behind baked PLY files), kept when its opacity there is ≥ 1/255.
//!
//! Fields: `x`, `y`, `z` (world, m), `rgb` (the rviz convention: 0x00RRGGBB packed into a
//! float32's bits), `opacity` (in [0, 1]); all float32, little-endian, 20 bytes a point.

use crate::msgs::sensor_msgs::{PointCloud2, PointField};
use crate::msgs::std_msgs::Header;
use crate::recon::{Snapshot, TrainedModel};
use crate::splat::Gaussians;
use crate::train::ply::{baked_at, base_rgb};

/// Bytes per point.
pub const POINT_STEP: u32 = 20;

/// The snapshot's Gaussians at its newest time, or `None` before the first step.
pub fn gaussian_cloud(snap: &Snapshot, header: Header) -> Option<PointCloud2> {
    let model = snap.model.as_ref()?;
    let t = snap.time_range.map_or(0.0, |(_, hi)| hi);
    let mut data = Vec::new();
    let mut n = 0u32;
    let mut add = |g: &Gaussians| {
        for i in 0..g.len() {
            let Some((p, _, op)) = baked_at(g, i, t, 1.0 / 255.0) else {
                continue;
            };
            if !p.iter().all(|v| v.is_finite()) {
                continue;
            }
            let c = base_rgb(g, i).map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u32);
            let rgb = f32::from_bits((c[0] << 16) | (c[1] << 8) | c[2]);
            for v in [p[0], p[1], p[2], rgb, op] {
                data.extend_from_slice(&v.to_le_bytes());
            }
            n += 1;
        }
    };
    match model {
        TrainedModel::Joint(g) => add(g),
        TrainedModel::PerLocation(p) => {
            for (_, g) in &p.sets {
                add(g);
            }
        }
    }
    let field = |name: &str, offset: u32| PointField {
        name: name.into(),
        offset,
        datatype: PointField::FLOAT32,
        count: 1,
    };
    Some(PointCloud2 {
        header,
        height: 1,
        width: n,
        fields: vec![
            field("x", 0),
            field("y", 4),
            field("z", 8),
            field("rgb", 12),
            field("opacity", 16),
        ],
        is_bigendian: false,
        point_step: POINT_STEP,
        row_step: POINT_STEP * n,
        data,
        is_dense: true,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::RosMessage;
    use crate::splat::{Appearance, Gaussian};

    #[test]
    fn a_red_gaussian_becomes_one_red_point_where_it_is_at_that_time() {
        let mut g = Gaussians::new(Appearance::Lite, false);
        // every channel set, so the packing's shifts and ors each show
        let mut red = Gaussian::isotropic([1.0, 2.0, 3.0], 0.1, 0.9, &[1.0, 0.5, 0.25]);
        red.motion[0] = 2.0; // 2 m per model unit along x
        red.t_center = 0.25;
        g.push(&red);
        let mut faded = Gaussian::isotropic([9.0, 9.0, 9.0], 0.1, 0.9, &[0.0, 1.0, 0.0]);
        faded.t_center = 0.0;
        faded.t_scale = (0.01f32).ln(); // gone long before t = 0.5
        g.push(&faded);
        let blue = Gaussian::isotropic([4.0, 5.0, 6.0], 0.1, 0.9, &[0.0, 0.0, 1.0]);
        g.push(&blue);
        let snap = Snapshot {
            step: 3,
            time_range: Some((0.0, 0.5)),
            frames: 1,
            model: Some(TrainedModel::Joint(g)),
        };
        let c = gaussian_cloud(&snap, Header::new(7, "world")).unwrap();
        assert_eq!(
            (c.width, c.height, c.point_step, c.row_step),
            (2, 1, 20, 40)
        );
        assert_eq!(c.data.len(), 40);
        let f = |k: usize| f32::from_le_bytes(c.data[4 * k..4 * k + 4].try_into().unwrap());
        let dt = 0.5 - red.t_center;
        assert!((f(0) - 1.5).abs() < 1e-5 && dt == 0.25, "x {}", f(0));
        assert_eq!((f(1), f(2)), (2.0, 3.0));
        assert_eq!(f(3).to_bits(), 0x00FF_8040, "packed rgb (255, 128, 64)");
        assert_eq!((f(5), f(6), f(7)), (4.0, 5.0, 6.0), "the second point");
        assert_eq!(f(8).to_bits(), 0x0000_00FF, "packed rgb (0, 0, 255)");
        let peak = 1.0 / (1.0 + (-0.9f32).exp());
        let want = peak * (-(0.25f32).powi(2)).exp();
        assert!((f(4) - want).abs() < 1e-6, "opacity {} vs {want}", f(4));
        let names: Vec<&str> = c.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["x", "y", "z", "rgb", "opacity"]);
        assert_eq!(PointCloud2::decode(&c.encode()).unwrap(), c);
        let empty = Snapshot {
            step: 0,
            time_range: None,
            frames: 0,
            model: None,
        };
        assert!(gaussian_cloud(&empty, Header::default()).is_none());
    }
}
