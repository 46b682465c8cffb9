//! Obstacles, each reduced to its point closest to a vehicle [Li2020, Sec. 3.2], and the
//! forward-looking sonar (FLS) that finds them.
//!
//! | symbol | meaning | unit | frame |
//! |---|---|---|---|
//! | P_i | vehicle position | m | NED |
//! | P_iq | obstacle q's point closest to P_i | m | NED |
//! | r_qe = ‖P_iq − P_i‖ | distance used by the potential f_p | m | – |
//! | Ω_i | obstacles vehicle i's sonar has seen up to now (cumulative) | – | – |
//!
//! Clearance is signed: the distance to the surface outside, minus the depth inside.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

/// An obstacle as a scenario gives it: `{"sphere": {...}}`, `{"cylinder": {...}}` or
/// `{"box": {...}}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Obstacle {
    /// A sphere.
    Sphere(Sphere),
    /// A vertical cylinder (axis along z), optionally capped.
    Cylinder(Cylinder),
    /// An axis-aligned box.
    Box(Cuboid),
}

impl Obstacle {
    /// A centre of the shape at the depth `z_m` where it is unbounded in depth [m], NED, and its
    /// extent from there along the unit direction `d` (the support function h(d) = max over the
    /// shape of (x − centre)·d) [m]; infinite along an unbounded axis.
    pub fn centre_and_extent(&self, z_m: f64, d: &Vector3<f64>) -> (Vector3<f64>, f64) {
        match self {
            Obstacle::Sphere(s) => (Vector3::from(s.center_m), s.radius_m),
            Obstacle::Box(b) => {
                let lo = Vector3::from(b.min_m);
                let hi = Vector3::from(b.max_m);
                let half = (hi - lo) / 2.0;
                ((lo + hi) / 2.0, half.x * d.x.abs() + half.y * d.y.abs() + half.z * d.z.abs())
            }
            Obstacle::Cylinder(c) => {
                let (z, half_z) = match (c.z_min_m, c.z_max_m) {
                    (Some(top), Some(bottom)) => ((top + bottom) / 2.0, (bottom - top) / 2.0),
                    _ => (z_m, f64::INFINITY),
                };
                let vertical = if d.z == 0.0 { 0.0 } else { half_z * d.z.abs() };
                let centre = Vector3::new(c.center_m[0], c.center_m[1], z);
                (centre, c.radius_m * d.x.hypot(d.y) + vertical)
            }
        }
    }
}

/// `{"center_m": [x, y, z], "radius_m": R}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sphere {
    /// Centre [m], NED.
    pub center_m: [f64; 3],
    /// Radius [m] > 0.
    pub radius_m: f64,
}

/// `{"center_m": [x, y], "radius_m": R, "z_min_m": top, "z_max_m": bottom}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cylinder {
    /// Axis position (x, y) [m].
    pub center_m: [f64; 2],
    /// Radius [m] > 0.
    pub radius_m: f64,
    /// Top of the cylinder (smallest z, NED) [m]; absent: unbounded (e.g. a pier from the surface).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z_min_m: Option<f64>,
    /// Bottom (largest z) [m]; absent: unbounded (e.g. to the seabed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z_max_m: Option<f64>,
}

/// `{"min_m": [x, y, z], "max_m": [x, y, z]}`: the corners of an axis-aligned box.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cuboid {
    /// Smallest corner [m], NED.
    pub min_m: [f64; 3],
    /// Largest corner [m], NED.
    pub max_m: [f64; 3],
}

/// The closest point of an obstacle to a vehicle, and the signed clearance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Closest {
    /// P_iq [m], NED (on the obstacle's surface).
    pub point: Vector3<f64>,
    /// Signed clearance [m]: ‖P_iq − P_i‖ outside, −(depth) inside.
    pub clearance_m: f64,
}

impl Obstacle {
    /// The point of the obstacle's surface closest to `p` and the signed clearance.
    pub fn closest(&self, p: &Vector3<f64>) -> Closest {
        match self {
            Obstacle::Sphere(s) => {
                let c = Vector3::from(s.center_m);
                let d = p - c;
                let n = d.norm();
                let dir = if n > 0.0 { d / n } else { Vector3::x() };
                Closest { point: c + dir * s.radius_m, clearance_m: n - s.radius_m }
            }
            Obstacle::Cylinder(cy) => {
                let (zmin, zmax) =
                    (cy.z_min_m.unwrap_or(f64::NEG_INFINITY), cy.z_max_m.unwrap_or(f64::INFINITY));
                let h = Vector3::new(p.x - cy.center_m[0], p.y - cy.center_m[1], 0.0);
                let n = h.norm();
                let dir = if n > 0.0 { h / n } else { Vector3::x() };
                let inside = n < cy.radius_m && p.z > zmin && p.z < zmax;
                if !inside {
                    let radial = dir * n.min(cy.radius_m);
                    let point = Vector3::new(
                        cy.center_m[0] + radial.x,
                        cy.center_m[1] + radial.y,
                        p.z.clamp(zmin, zmax),
                    );
                    return Closest { point, clearance_m: (point - p).norm() };
                }
                // Inside: the nearest of the side wall and the two caps.
                let to_side = cy.radius_m - n;
                let (to_top, to_bottom) = (p.z - zmin, zmax - p.z);
                let depth = to_side.min(to_top).min(to_bottom);
                let point = if depth == to_side {
                    Vector3::new(
                        cy.center_m[0] + dir.x * cy.radius_m,
                        cy.center_m[1] + dir.y * cy.radius_m,
                        p.z,
                    )
                } else if depth == to_top {
                    Vector3::new(p.x, p.y, zmin)
                } else {
                    Vector3::new(p.x, p.y, zmax)
                };
                Closest { point, clearance_m: -depth }
            }
            Obstacle::Box(b) => {
                let (lo, hi) = (Vector3::from(b.min_m), Vector3::from(b.max_m));
                let clamped = p.zip_zip_map(&lo, &hi, |x, l, h| x.clamp(l, h));
                if clamped != *p {
                    return Closest { point: clamped, clearance_m: (clamped - p).norm() };
                }
                // Inside: project onto the nearest face.
                let mut best = (f64::INFINITY, 0, 0.0);
                for k in 0..3 {
                    for face in [lo[k], hi[k]] {
                        let d = (p[k] - face).abs();
                        if d < best.0 {
                            best = (d, k, face);
                        }
                    }
                }
                let mut point = *p;
                point[best.1] = best.2;
                Closest { point, clearance_m: -best.0 }
            }
        }
    }
}

/// The forward-looking sonar's field of view, about the body x axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sonar {
    /// Range [m]. Default 50.
    #[serde(default = "default_range")]
    pub range_m: f64,
    /// Half-angle in azimuth [deg] (±). Default 60.
    #[serde(default = "default_azimuth")]
    pub azimuth_deg: f64,
    /// Half-angle in elevation [deg] (±). Default 20.
    #[serde(default = "default_elevation")]
    pub elevation_deg: f64,
}

fn default_range() -> f64 {
    50.0
}
fn default_azimuth() -> f64 {
    60.0
}
fn default_elevation() -> f64 {
    20.0
}

impl Default for Sonar {
    fn default() -> Self {
        Self {
            range_m: default_range(),
            azimuth_deg: default_azimuth(),
            elevation_deg: default_elevation(),
        }
    }
}

impl Sonar {
    /// Whether `target` is in the cone of a vehicle at `p` whose body-to-NED rotation is `r_nb`.
    /// A vehicle touching or inside an obstacle always "sees" it.
    pub fn sees(&self, p: &Vector3<f64>, r_nb: &Matrix3<f64>, target: &Closest) -> bool {
        if target.clearance_m <= 0.0 {
            return true;
        }
        let d = r_nb.transpose() * (target.point - p);
        let range = d.norm();
        if range > self.range_m {
            return false;
        }
        let azimuth = d.y.atan2(d.x);
        let elevation = (-d.z).atan2(d.x.hypot(d.y));
        azimuth.abs() <= self.azimuth_deg.to_radians()
            && elevation.abs() <= self.elevation_deg.to_radians()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::model::rotation_zyx;

    fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    #[test]
    fn sphere_closest_point_and_clearance() {
        let s = Obstacle::Sphere(Sphere { center_m: [200.0, 1.5, 3.5], radius_m: 3.0 });
        let c = s.closest(&v(190.0, 1.5, 3.5));
        assert!((c.point - v(197.0, 1.5, 3.5)).norm() < 1e-12);
        assert!((c.clearance_m - 7.0).abs() < 1e-12);
        let inside = s.closest(&v(201.0, 1.5, 3.5));
        assert!((inside.clearance_m + 2.0).abs() < 1e-12);
        assert!((inside.point - v(203.0, 1.5, 3.5)).norm() < 1e-12);
    }

    #[test]
    fn cylinder_side_cap_and_inside() {
        let cy = Obstacle::Cylinder(Cylinder {
            center_m: [0.0, 0.0],
            radius_m: 2.0,
            z_min_m: Some(10.0),
            z_max_m: None,
        });
        let side = cy.closest(&v(5.0, 0.0, 20.0));
        assert!(
            (side.point - v(2.0, 0.0, 20.0)).norm() < 1e-12
                && (side.clearance_m - 3.0).abs() < 1e-12
        );
        let above = cy.closest(&v(1.0, 0.0, 4.0));
        assert!(
            (above.point - v(1.0, 0.0, 10.0)).norm() < 1e-12
                && (above.clearance_m - 6.0).abs() < 1e-12
        );
        let corner = cy.closest(&v(5.0, 0.0, 6.0));
        assert!((corner.clearance_m - 5.0).abs() < 1e-12);
        let inside = cy.closest(&v(1.5, 0.0, 30.0));
        assert!(
            (inside.clearance_m + 0.5).abs() < 1e-12
                && (inside.point - v(2.0, 0.0, 30.0)).norm() < 1e-12
        );
    }

    #[test]
    fn box_outside_and_inside() {
        let b = Obstacle::Box(Cuboid { min_m: [0.0, 0.0, 0.0], max_m: [4.0, 2.0, 1.0] });
        let out = b.closest(&v(7.0, 6.0, 0.5));
        assert!(
            (out.point - v(4.0, 2.0, 0.5)).norm() < 1e-12 && (out.clearance_m - 5.0).abs() < 1e-12
        );
        let inside = b.closest(&v(1.0, 1.0, 0.8));
        assert!(
            (inside.clearance_m + 0.2).abs() < 1e-12
                && (inside.point - v(1.0, 1.0, 1.0)).norm() < 1e-12
        );
    }

    #[test]
    fn sonar_cone_range_azimuth_and_elevation() {
        let sonar = Sonar::default();
        let p = v(0.0, 0.0, 0.0);
        let heading_north = rotation_zyx(0.0, 0.0, 0.0);
        let at = |x: f64, y: f64, z: f64| Closest { point: v(x, y, z), clearance_m: 1.0 };
        assert!(sonar.sees(&p, &heading_north, &at(40.0, 0.0, 0.0)));
        assert!(!sonar.sees(&p, &heading_north, &at(51.0, 0.0, 0.0)), "beyond range");
        assert!(!sonar.sees(&p, &heading_north, &at(-10.0, 0.0, 0.0)), "behind");
        // 59° to starboard is in, 61° is out.
        let az = |deg: f64| at(30.0 * deg.to_radians().cos(), 30.0 * deg.to_radians().sin(), 0.0);
        assert!(
            sonar.sees(&p, &heading_north, &az(59.0)) && !sonar.sees(&p, &heading_north, &az(61.0))
        );
        // Elevation: 19° up (z negative in NED) in, 21° out.
        let el = |deg: f64| at(30.0 * deg.to_radians().cos(), 0.0, -30.0 * deg.to_radians().sin());
        assert!(
            sonar.sees(&p, &heading_north, &el(19.0)) && !sonar.sees(&p, &heading_north, &el(21.0))
        );
        // The cone turns with the vehicle: heading east, a target to the east is ahead.
        let heading_east = rotation_zyx(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        assert!(sonar.sees(&p, &heading_east, &at(0.0, 40.0, 0.0)));
        assert!(!sonar.sees(&p, &heading_east, &at(40.0, 0.0, 0.0)));
        // Touching an obstacle: always seen.
        assert!(sonar.sees(
            &p,
            &heading_north,
            &Closest { point: v(-1.0, 0.0, 0.0), clearance_m: -0.1 }
        ));
    }
}
