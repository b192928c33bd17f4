//! Dynamic agents: vehicles driving along lanes and pedestrians walking on sidewalks and
//! crosswalks. Each agent's pose is a closed-form function of time t (seconds), so any
//! frame can be rendered independently and reproducibly.

use super::materials::Material;
use super::trace::{Prim, Shape};
use glam::{DVec2, DVec3};

/// How an agent moves along its straight path.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Motion {
    /// s(t) = (s0 + v t) mod length: traffic that re-enters at the start of the lane.
    Wrap,
    /// Back and forth over the path (pedestrians pacing a sidewalk or crosswalk).
    PingPong,
}

/// A straight path: `start + dir · s`, s in [0, length].
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Path {
    pub start: DVec2,
    /// Unit vector, one of ±x, ±y (roads are axis-aligned).
    pub dir: DVec2,
    pub length: f64,
    /// Metres per second (0 for a vehicle waiting at a signal).
    pub speed: f64,
    /// Arc length at t = 0.
    pub s0: f64,
    pub motion: Motion,
}

impl Path {
    /// Position and heading at time t.
    pub fn at(&self, t: f64) -> (DVec2, DVec2) {
        let raw = self.s0 + self.speed * t;
        match self.motion {
            Motion::Wrap => {
                let s = raw.rem_euclid(self.length.max(1e-9));
                (self.start + self.dir * s, self.dir)
            }
            Motion::PingPong => {
                let l = self.length.max(1e-9);
                let s = raw.rem_euclid(2.0 * l);
                if s <= l {
                    (self.start + self.dir * s, self.dir)
                } else {
                    (self.start + self.dir * (2.0 * l - s), -self.dir)
                }
            }
        }
    }
}

/// What an agent is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum AgentKind {
    /// Car, van or truck: a body box, a cabin box and four wheel blocks.
    Vehicle {
        length: f64,
        width: f64,
        /// Body top; the cabin sits on it up to `height`.
        body_h: f64,
        height: f64,
        /// Cabin length as a fraction of the vehicle length and its offset toward the rear.
        cabin_frac: f64,
        cabin_shift: f64,
        paint: [f32; 3],
    },
    /// Walker: legs and torso cylinders and an ellipsoid head, ~1.6–1.85 m tall.
    Pedestrian {
        height: f64,
        shirt: [f32; 3],
        trousers: [f32; 3],
        skin: [f32; 3],
    },
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Agent {
    pub kind: AgentKind,
    pub path: Path,
}

impl Agent {
    /// Appends the agent's primitives at time t (world frame).
    pub fn prims_at(&self, t: f64, out: &mut Vec<Prim>) {
        let (pos, heading) = self.path.at(t);
        match self.kind {
            AgentKind::Vehicle {
                length,
                width,
                body_h,
                height,
                cabin_frac,
                cabin_shift,
                paint,
            } => {
                let along = DVec2::new(heading.x.abs(), heading.y.abs());
                let across = DVec2::new(along.y, along.x);
                let half = along * (0.5 * length) + across * (0.5 * width);
                let lift = 0.28;
                out.push(Prim::cuboid(
                    DVec3::new(pos.x - half.x, pos.y - half.y, lift),
                    DVec3::new(pos.x + half.x, pos.y + half.y, body_h),
                    Material::CarBody {
                        rgb: paint,
                        heading: [heading.x as f32, heading.y as f32],
                    },
                ));
                let cab_len = cabin_frac * length;
                let cab_c = pos - heading * (cabin_shift * length);
                let ch = along * (0.5 * cab_len) + across * (0.5 * width - 0.08);
                out.push(Prim::cuboid(
                    DVec3::new(cab_c.x - ch.x, cab_c.y - ch.y, body_h),
                    DVec3::new(cab_c.x + ch.x, cab_c.y + ch.y, height),
                    Material::CarCabin {
                        rgb: paint,
                        z0: body_h as f32,
                        z1: height as f32,
                        centre: [cab_c.x as f32, cab_c.y as f32],
                        heading: [heading.x as f32, heading.y as f32],
                        half_len: (0.5 * cab_len) as f32,
                        half_wid: (0.5 * width - 0.08) as f32,
                    },
                ));
                let tyre = Material::Plain {
                    rgb: [0.03, 0.03, 0.03],
                    grain: 0.2,
                };
                let wr = 0.34;
                for fs in [-1.0, 1.0] {
                    for side in [-1.0, 1.0] {
                        let wc = pos
                            + heading * (fs * (0.5 * length - 0.85))
                            + across * (side * (0.5 * width - 0.12));
                        let wh = along * wr + across * 0.13;
                        out.push(Prim::cuboid(
                            DVec3::new(wc.x - wh.x, wc.y - wh.y, 0.0),
                            DVec3::new(wc.x + wh.x, wc.y + wh.y, 2.0 * wr),
                            tyre,
                        ));
                    }
                }
            }
            AgentKind::Pedestrian {
                height,
                shirt,
                trousers,
                skin,
            } => {
                let s = height / 1.75;
                let hip = 0.86 * s;
                let shoulder = 1.46 * s;
                out.push(Prim::new(
                    Shape::CylZ {
                        c: pos,
                        r: 0.15 * s,
                        z0: 0.0,
                        z1: hip,
                    },
                    Material::Plain {
                        rgb: trousers,
                        grain: 0.25,
                    },
                ));
                out.push(Prim::new(
                    Shape::CylZ {
                        c: pos,
                        r: 0.2 * s,
                        z0: hip,
                        z1: shoulder,
                    },
                    Material::Plain {
                        rgb: shirt,
                        grain: 0.25,
                    },
                ));
                let hr = 0.145 * s;
                out.push(Prim::new(
                    Shape::Ellipsoid {
                        c: DVec3::new(pos.x, pos.y, height - hr),
                        r: DVec3::new(0.11 * s, 0.11 * s, hr),
                    },
                    Material::Plain {
                        rgb: skin,
                        grain: 0.1,
                    },
                ));
            }
        }
    }

    /// Bounding radius in the ground plane around the path point (for placement checks).
    pub fn radius(&self) -> f64 {
        match self.kind {
            AgentKind::Vehicle { length, .. } => 0.5 * length,
            AgentKind::Pedestrian { .. } => 0.25,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_and_pingpong_paths() {
        let p = Path {
            start: DVec2::new(0.0, 0.0),
            dir: DVec2::X,
            length: 10.0,
            speed: 2.0,
            s0: 1.0,
            motion: Motion::Wrap,
        };
        assert_eq!(p.at(0.0).0, DVec2::new(1.0, 0.0));
        assert!((p.at(5.0).0.x - 1.0).abs() < 1e-12); // 11 mod 10
        let q = Path {
            motion: Motion::PingPong,
            ..p
        };
        let (pos, h) = q.at(5.0); // s = 11 → back at 9 going −x
        assert!((pos.x - 9.0).abs() < 1e-12);
        assert_eq!(h, -DVec2::X);
    }

    #[test]
    fn vehicle_parts_follow_heading() {
        let a = Agent {
            kind: AgentKind::Vehicle {
                length: 4.4,
                width: 1.8,
                body_h: 1.0,
                height: 1.5,
                cabin_frac: 0.5,
                cabin_shift: 0.05,
                paint: [0.5, 0.1, 0.1],
            },
            path: Path {
                start: DVec2::new(0.0, 5.0),
                dir: DVec2::Y,
                length: 100.0,
                speed: 10.0,
                s0: 0.0,
                motion: Motion::Wrap,
            },
        };
        let mut v = Vec::new();
        a.prims_at(1.0, &mut v);
        assert_eq!(v.len(), 6);
        // driving along +y: the body is long in y and centred at y = 15
        let b = v[0];
        assert!(((b.hi.y - b.lo.y) - 4.4).abs() < 1e-9);
        assert!(((b.hi.x - b.lo.x) - 1.8).abs() < 1e-9);
        assert!((0.5 * (b.hi.y + b.lo.y) - 15.0).abs() < 1e-9);
    }
}
