//! Geometry of a Type 2 (IEC 62196-2) vehicle inlet and charger plug, and the contact
//! points between them.
//!
//! # Dimensions, and where they come from
//!
//! IEC 62196-2's standard sheets are not public; these values come from public
//! descriptions and are otherwise assumptions, chosen to be plausible and stated here so
//! they can be replaced by measured ones. The uncertain ones (clearances, chamfer,
//! engagement depths, grips, the latch) are parameters of [`super::model`], each with a
//! plausible range and its source (`docs/simulator-model.md`); the values below are
//! their nominal ones:
//!
//! | feature | value | source |
//! |---|---|---|
//! | inlet cavity ("shroud"): circle with a flat top | Ø 55 mm, flat 22 mm above the axis | shape: public descriptions ("circular, with a flattened top edge"); size: assumption inside the connector's public Ø 70 mm outline |
//! | plug nose radial clearance in the cavity | 0.5 mm | assumption |
//! | entrance chamfer of the cavity | 3 mm × 45° | assumption |
//! | socket depth (plug face to the cavity floor) | 34.8 mm | the paper |
//! | pins: PE, N, L1, L2, L3 | Ø 6 mm | PE Ø 6 mm: public pinout descriptions; power pins: assumption |
//! | pins: CP, PP | Ø 3 mm | assumption |
//! | pin layout (view into the inlet, y up) | top row PP, CP; middle N, PE, L1; bottom L3, L2 | public pinout descriptions; coordinates: assumption |
//! | contact-tube (sleeve) radial clearance on its pin | 0.15 mm, entry chamfer 1 mm, pin tip rounded 0.5 mm | "openings shall be rounded or chamfered" (the standard's sheets, as quoted publicly); sizes: assumption |
//! | where each pin starts to engage (plug depth) | PE 12 mm, N/L 14 mm, PP 16 mm, CP 20 mm | assumption; PE first-make and CP last-make as the standard requires |
//! | sleeve grip at full engagement | 6 N per power/PE pin, 2 N per signal pin (34 N in all) | assumption, "well below the 75.6 N reference" |
//! | latch detent near full depth | ±15 N over 3 mm ending 1 mm before the floor | assumption |
//!
//! # Frames
//!
//! Socket frame `s`: origin at the mouth centre (the cavity's opening, where the chamfer
//! starts), `z_s` into the socket, `y_s` up towards the flat. Charger frame `c`: origin
//! at the centre of the plug's front face, `z_c` along insertion, `y_c` towards the plug's
//! flat. Seated and aligned, `c` is `s` moved by the depth along `z_s`.
//!
//! # Contacts
//!
//! Contact is evaluated between sampled features, the way Whitney's quasi-static analysis
//! treats a peg in a hole: the plug's front rim against the cavity (its chamfer, wall,
//! floor and the car's face around it — one-point contact), the cavity's inner mouth
//! edge against the plug's nose (the second point of two-point contact, which makes
//! wedging possible), each pin tip against its sleeve (chamfer, wall, or stubbing on the
//! plug face), and each sleeve mouth against its pin's body. Each contact reports a
//! penetration depth, the unit direction of the force it puts on the plug, and the point
//! where it acts; [`super::world`] turns that into penalty forces with Coulomb friction.
//! The rim and edge are sampled at [`RIM_SAMPLES`] points: the sagitta between samples,
//! `R(1 − cos(π/N))` ≈ 0.1 mm, is the model's "roughness" and is small against the 0.5 mm
//! clearance.

use nalgebra::{Matrix3, Point3, Vector3};

use crate::frames::{Charger, Pose, Socket};

/// Samples on the plug rim and on the cavity mouth edge (each).
pub const RIM_SAMPLES: usize = 36;

/// One of the seven contacts of a Type 2 connector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PinName {
    /// Proximity pilot.
    Pp,
    /// Control pilot.
    Cp,
    /// Neutral.
    N,
    /// Protective earth.
    Pe,
    /// Line 1.
    L1,
    /// Line 2.
    L2,
    /// Line 3.
    L3,
}

/// A pin of the inlet and the sleeve (contact tube) of the plug that receives it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pin {
    /// Which contact.
    pub name: PinName,
    /// Axis position in the `x–y` plane of `s` (and, the same, of `c`) (m).
    pub xy_m: [f64; 2],
    /// Pin radius (m).
    pub radius_m: f64,
    /// Plug depth at which the pin tip reaches the plug face (m).
    pub engage_depth_m: f64,
    /// Sleeve grip at full engagement (N): the axial friction it can hold.
    pub grip_n: f64,
}

impl Pin {
    /// Where the pin's sleeve mouth is on the plug face, in `c` (m).
    #[must_use]
    pub const fn mouth_c(&self) -> Point3<f64> {
        Point3::new(self.xy_m[0], self.xy_m[1], 0.0)
    }
}

/// The dimensions of plug and socket (module docs for their sources).
#[derive(Debug, Clone, PartialEq)]
pub struct Type2Geometry {
    /// Cavity radius (m).
    pub cavity_radius_m: f64,
    /// Height of the cavity's flat above its axis (m).
    pub cavity_flat_m: f64,
    /// Radial clearance between plug nose and cavity (m).
    pub clearance_m: f64,
    /// Size of the 45° entrance chamfer (m).
    pub chamfer_m: f64,
    /// Depth of the cavity: plug face to floor when seated (m).
    pub depth_m: f64,
    /// Length of the plug's nose behind its face (m).
    pub nose_length_m: f64,
    /// The seven pins.
    pub pins: [Pin; 7],
    /// Radial clearance of a sleeve on its pin (m).
    pub sleeve_clearance_m: f64,
    /// Sleeve entry chamfer (m).
    pub sleeve_chamfer_m: f64,
    /// Rounding of the pin tips (m).
    pub pin_tip_round_m: f64,
    /// Engaged length over which a sleeve's grip builds up (m).
    pub grip_ramp_m: f64,
    /// Peak force of the latch detent against the plug going in (N).
    pub latch_force_n: f64,
    /// How many times harder the detent holds the plug against coming out than it resists
    /// going in: a snap-fit's retention face is steeper than its entry ramp. 1 is a
    /// symmetric bump.
    pub latch_pull_ratio: f64,
    /// Width of the latch detent (m).
    pub latch_width_m: f64,
    /// Where the detent ends, before the floor (m).
    pub latch_end_before_floor_m: f64,
}

impl Default for Type2Geometry {
    fn default() -> Self {
        let mm = 1e-3;
        let pin = |name, x: f64, y: f64, d: f64, engage: f64, grip| Pin {
            name,
            xy_m: [x * mm, y * mm],
            radius_m: d * mm / 2.0,
            engage_depth_m: engage * mm,
            grip_n: grip,
        };
        Self {
            cavity_radius_m: 27.5 * mm,
            cavity_flat_m: 22.0 * mm,
            clearance_m: 0.5 * mm,
            chamfer_m: 3.0 * mm,
            depth_m: 34.8 * mm,
            nose_length_m: 45.0 * mm,
            pins: [
                pin(PinName::Pp, -7.5, 13.0, 3.0, 16.0, 2.0),
                pin(PinName::Cp, 7.5, 13.0, 3.0, 20.0, 2.0),
                pin(PinName::N, -14.5, 0.0, 6.0, 14.0, 6.0),
                pin(PinName::Pe, 0.0, 0.0, 6.0, 12.0, 6.0),
                pin(PinName::L1, 14.5, 0.0, 6.0, 14.0, 6.0),
                pin(PinName::L3, -8.0, -14.0, 6.0, 14.0, 6.0),
                pin(PinName::L2, 8.0, -14.0, 6.0, 14.0, 6.0),
            ],
            sleeve_clearance_m: 0.15 * mm,
            sleeve_chamfer_m: 1.0 * mm,
            pin_tip_round_m: 0.5 * mm,
            grip_ramp_m: 4.0 * mm,
            latch_force_n: 15.0,
            latch_pull_ratio: 1.0,
            latch_width_m: 3.0 * mm,
            latch_end_before_floor_m: 1.0 * mm,
        }
    }
}

impl Type2Geometry {
    /// The axial friction a sleeve can hold on `pin` engaged by `engaged_m` (N): its grip
    /// builds up over the first [`Type2Geometry::grip_ramp_m`] of engagement.
    #[must_use]
    pub fn grip_capacity_n(&self, pin: &Pin, engaged_m: f64) -> f64 {
        pin.grip_n * (engaged_m / self.grip_ramp_m).min(1.0)
    }

    /// Plug nose radius (m).
    #[must_use]
    pub fn nose_radius_m(&self) -> f64 {
        self.cavity_radius_m - self.clearance_m
    }

    /// Height of the plug nose's flat above its axis (m).
    #[must_use]
    pub fn nose_flat_m(&self) -> f64 {
        self.cavity_flat_m - self.clearance_m
    }

    /// The axial force of the latch detent on the plug (N, along `+z_s`) at plug depth
    /// `z`: a bump with an entry ramp and a steeper retention face. Going in, the ramp
    /// resists with up to [`Self::latch_force_n`] and the face then pulls the plug home
    /// with up to `latch_pull_ratio` times that over a shorter way; coming out, the other
    /// way round. Each flank is a half sine, and the ramp is `ratio` times longer than the
    /// face, so the bump is conservative: the work in equals the work out. With a ratio
    /// of 1 it is one full sine over the width.
    #[must_use]
    pub fn latch_force_n(&self, depth_m: f64) -> f64 {
        let end = self.depth_m - self.latch_end_before_floor_m;
        let start = end - self.latch_width_m;
        if depth_m <= start || depth_m >= end {
            return 0.0;
        }
        let ratio = self.latch_pull_ratio;
        let ramp_m = self.latch_width_m * ratio / (1.0 + ratio);
        let pi = std::f64::consts::PI;
        if depth_m < start + ramp_m {
            -self.latch_force_n * (pi * (depth_m - start) / ramp_m).sin()
        } else {
            let face_m = self.latch_width_m - ramp_m;
            self.latch_force_n * ratio * (pi * (depth_m - start - ramp_m) / face_m).sin()
        }
    }

    /// Sample points of a D outline (radius `r`, flat at `h`) in its own `x–y` plane:
    /// evenly spaced in angle on the arc, the ones above the flat projected onto it.
    #[must_use]
    pub fn d_outline(r: f64, h: f64) -> [[f64; 2]; RIM_SAMPLES] {
        let mut pts = [[0.0; 2]; RIM_SAMPLES];
        let half_flat = (r * r - h * h).max(0.0).sqrt();
        for (i, p) in pts.iter_mut().enumerate() {
            #[allow(clippy::cast_precision_loss)] // i < RIM_SAMPLES
            let a = std::f64::consts::TAU * (i as f64 + 0.5) / RIM_SAMPLES as f64;
            let (x, y) = (r * a.cos(), r * a.sin());
            *p = if y > h {
                [x.clamp(-half_flat, half_flat), h]
            } else {
                [x, y]
            };
        }
        pts
    }
}

/// Which feature pair a contact belongs to (for friction state and telemetry).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ContactFeature {
    /// Plug rim sample `i` against the cavity (chamfer, wall, floor or car face).
    Rim(u8),
    /// Cavity mouth-edge sample `i` against the plug nose.
    Edge(u8),
    /// Pin `i`'s tip against its sleeve (or the plug face).
    PinTip(u8),
    /// Sleeve `i`'s mouth against its pin's body.
    SleeveMouth(u8),
}

impl ContactFeature {
    /// A dense index for per-contact state: `0 .. ContactFeature::COUNT`.
    #[must_use]
    pub fn index(self) -> usize {
        match self {
            Self::Rim(i) => usize::from(i),
            Self::Edge(i) => RIM_SAMPLES + usize::from(i),
            Self::PinTip(i) => 2 * RIM_SAMPLES + usize::from(i),
            Self::SleeveMouth(i) => 2 * RIM_SAMPLES + 7 + usize::from(i),
        }
    }

    /// How many distinct features there are.
    pub const COUNT: usize = 2 * RIM_SAMPLES + 14;
}

/// One penetrating contact, in socket coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    /// Which features touch.
    pub feature: ContactFeature,
    /// Where the force acts (m, in `s`).
    pub point_s: Point3<f64>,
    /// Unit direction of the normal force on the plug (in `s`).
    pub normal_s: Vector3<f64>,
    /// Penetration along the normal (m, > 0).
    pub depth_m: f64,
}

/// Precomputed sample points and the contact query.
#[derive(Debug, Clone)]
pub struct ContactModel {
    geometry: Type2Geometry,
    /// Plug rim samples in `c` (on the front face, `z_c = 0`).
    rim_c: [Point3<f64>; RIM_SAMPLES],
    /// Cavity inner mouth-edge samples in `s` (where the chamfer meets the wall).
    edge_s: [Point3<f64>; RIM_SAMPLES],
}

const COS_45: f64 = std::f64::consts::FRAC_1_SQRT_2;

impl ContactModel {
    /// Samples the rim and edge of `geometry`.
    #[must_use]
    pub fn new(geometry: Type2Geometry) -> Self {
        let rim = Type2Geometry::d_outline(geometry.nose_radius_m(), geometry.nose_flat_m());
        let edge = Type2Geometry::d_outline(geometry.cavity_radius_m, geometry.cavity_flat_m);
        let rim_c = rim.map(|[x, y]| Point3::new(x, y, 0.0));
        let edge_s = edge.map(|[x, y]| Point3::new(x, y, geometry.chamfer_m));
        Self {
            geometry,
            rim_c,
            edge_s,
        }
    }

    /// The geometry.
    #[must_use]
    pub const fn geometry(&self) -> &Type2Geometry {
        &self.geometry
    }

    /// Every penetrating contact for the plug at `socket_from_charger` (the pose of `c` in
    /// `s`), appended to `out` (cleared first); and how far each pin is engaged in its
    /// sleeve past the chamfer (m, 0 if not), in `engaged_m` — what the sleeve's grip acts on.
    pub fn contacts(
        &self,
        socket_from_charger: &Pose<Socket, Charger>,
        out: &mut Vec<Contact>,
        engaged_m: &mut [f64; 7],
    ) {
        out.clear();
        *engaged_m = [0.0; 7];
        let g = &self.geometry;
        let iso = socket_from_charger.isometry();
        let face_centre = iso.translation.vector;
        let axis = iso.rotation * Vector3::z();
        // Far in front of the mouth: nothing can touch (the rim leads the centre by at
        // most its radius).
        if face_centre.z + g.nose_radius_m() * (1.0 - axis.z * axis.z).max(0.0).sqrt() < 0.0 {
            return;
        }
        // One rotation matrix per query: cheaper than a quaternion per point.
        let rot = iso.rotation.to_rotation_matrix().into_inner();
        let rot_t = rot.transpose();
        let (rim_clear, edge_clear) = self.clear_of_walls(&rot, &face_centre);
        if !rim_clear {
            // The rim lies in the face plane (z_c = 0): two columns of the rotation do.
            let (x_axis, y_axis) = (rot.column(0), rot.column(1));
            for (i, p_c) in self.rim_c.iter().enumerate() {
                let p_s = Point3::from(x_axis * p_c.x + y_axis * p_c.y + face_centre);
                if let Some((normal_s, depth_m)) = self.rim_against_cavity(&p_s) {
                    out.push(Contact {
                        feature: ContactFeature::Rim(index_u8(i)),
                        point_s: p_s,
                        normal_s,
                        depth_m,
                    });
                }
            }
        }
        // The mouth edge can only touch the nose once the plug face is past it.
        if face_centre.z > 0.0 && !edge_clear {
            for (i, q_s) in self.edge_s.iter().enumerate() {
                let q_c = Point3::from(rot_t * (q_s.coords - face_centre));
                if let Some((n_out_c, depth_m)) = self.edge_against_nose(&q_c) {
                    out.push(Contact {
                        feature: ContactFeature::Edge(index_u8(i)),
                        point_s: *q_s,
                        // Pushed away from the edge: against the nose's outward normal.
                        normal_s: -(rot * n_out_c),
                        depth_m,
                    });
                }
            }
        }
        for (i, (pin, engaged)) in g.pins.iter().zip(engaged_m.iter_mut()).enumerate() {
            *engaged = self.pin_contacts(index_u8(i), pin, (&rot, &rot_t), &face_centre, out);
        }
    }

    /// Whether the plug, at rotation `rot` and face centre `t` (in `s`), is provably clear
    /// of (rim) the cavity's walls and floor, and (edge) the mouth edge — bounds over the
    /// whole outline, so that the common, well-centred case skips the per-point tests.
    /// Each bound only ever says "clear" where every point's own test would.
    fn clear_of_walls(&self, rot: &Matrix3<f64>, t: &Vector3<f64>) -> (bool, bool) {
        let g = &self.geometry;
        let (r_p, h_p) = (g.nose_radius_m(), g.nose_flat_m());
        let (r_b, h_b) = (g.cavity_radius_m, g.cavity_flat_m);
        let cos_tilt = rot[(2, 2)];
        if cos_tilt <= 0.0 || rot[(1, 1)] <= 0.0 {
            return (false, false);
        }
        let sin_tilt = (1.0 - cos_tilt * cos_tilt).max(0.0).sqrt();
        // Rim point p = t + R·(x, y, 0) with |(x, y)| ≤ R_p and y ≤ h_p: its radius is at
        // most |t_xy| + R_p, its height at most t_y + |r10|·R_p + r11·h_p, its depth at
        // most t_z + R_p·sin(tilt); the cavity is nowhere narrower than R_b and h_b.
        let rim = t.xy().norm() + r_p <= r_b
            && t.y + rot[(1, 0)].abs() * r_p + rot[(1, 1)] * h_p <= h_b
            && t.z + r_p * sin_tilt <= g.depth_m;
        // Edge points lie in the plane z = chamfer. An arc point is at least
        // (R_b − |a_xy|)·cos(tilt) from the nose axis, a being where the axis crosses the
        // plane; a flat point (x, h_b), |x| ≤ w_b, has y_c = col₁(R)·(q − t) at least
        // r11·(h_b − t_y) + r21·(c − t_z) − |r01|·(w_b + |t_x|).
        let axis = rot.column(2);
        let a = t + axis * ((g.chamfer_m - t.z) / cos_tilt);
        let arc = (r_b - a.xy().norm()) * cos_tilt >= r_p;
        let w_b = (r_b * r_b - h_b * h_b).max(0.0).sqrt();
        let flat = rot[(1, 1)] * (h_b - t.y) + rot[(2, 1)] * (g.chamfer_m - t.z)
            - rot[(0, 1)].abs() * (w_b + t.x.abs())
            >= h_p;
        (rim, arc && flat)
    }

    /// A plug rim point `p` (in `s`) against the cavity: the chamfer, the wall, the floor,
    /// or the car's face around the mouth; the shallowest way out wins.
    fn rim_against_cavity(&self, p: &Point3<f64>) -> Option<(Vector3<f64>, f64)> {
        let g = &self.geometry;
        if p.z <= 0.0 {
            return None;
        }
        let widen = (g.chamfer_m - p.z).max(0.0);
        let r2 = p.x * p.x + p.y * p.y;
        let allowed = g.cavity_radius_m + widen;
        // The common case, inside the cavity and short of the floor: no square root.
        if r2 <= allowed * allowed && p.y <= g.cavity_flat_m + widen && p.z <= g.depth_m {
            return None;
        }
        let r = r2.sqrt();
        let over_arc = r - (g.cavity_radius_m + widen);
        let over_flat = p.y - (g.cavity_flat_m + widen);
        let mut best: Option<(Vector3<f64>, f64)> = None;
        let mut consider = |n: Vector3<f64>, d: f64| {
            if d > 0.0 && best.is_none_or(|(_, b)| d < b) {
                best = Some((n, d));
            }
        };
        if over_arc > 0.0 || over_flat > 0.0 {
            // Inside the material beside the cavity: out through the face, or back into
            // the cavity across whichever wall (arc or flat) is further exceeded.
            consider(-Vector3::z(), p.z);
            let chamfer = p.z < g.chamfer_m;
            let (lateral, d) = if over_arc >= over_flat {
                (Vector3::new(-p.x / r, -p.y / r, 0.0), over_arc)
            } else {
                (-Vector3::y(), over_flat)
            };
            if chamfer {
                // The 45° cone pushes inwards and back out of the socket.
                consider((lateral - Vector3::z()) * COS_45, d * COS_45);
            } else {
                consider(lateral, d);
            }
        }
        if p.z > g.depth_m {
            consider(-Vector3::z(), p.z - g.depth_m);
        }
        best
    }

    /// A cavity edge point `q` (in `c`) against the plug's nose: returns the nose's
    /// outward normal (in `c`) at the nearest surface and the penetration.
    fn edge_against_nose(&self, q: &Point3<f64>) -> Option<(Vector3<f64>, f64)> {
        let g = &self.geometry;
        // Along the nose, behind the face: near the face the rim contacts take over.
        if q.z >= -0.5 * g.chamfer_m || q.z < -g.nose_length_m {
            return None;
        }
        let r2 = q.x * q.x + q.y * q.y;
        let into_flat = g.nose_flat_m() - q.y;
        if r2 >= g.nose_radius_m() * g.nose_radius_m() || into_flat <= 0.0 {
            return None;
        }
        let r = r2.sqrt();
        let into_arc = g.nose_radius_m() - r;
        if into_arc <= into_flat {
            (r > 0.0).then(|| (Vector3::new(q.x / r, q.y / r, 0.0), into_arc))
        } else {
            Some((Vector3::y(), into_flat))
        }
    }

    /// The pin's tip against its sleeve, and the sleeve's mouth against the pin's body;
    /// returns the pin's engaged length (m). `rot` (and its transpose `rot_t`) and
    /// `face_centre` are the charger's pose in the socket frame.
    fn pin_contacts(
        &self,
        i: u8,
        pin: &Pin,
        (rot, rot_t): (&Matrix3<f64>, &Matrix3<f64>),
        face_centre: &Vector3<f64>,
        out: &mut Vec<Contact>,
    ) -> f64 {
        let g = &self.geometry;
        // Quick reject: the plug face has not reached this pin's tip yet.
        let tip_depth_s = pin.engage_depth_m;
        let lead = g.nose_radius_m(); // the face can lead its centre by up to this
        if face_centre.z + lead < tip_depth_s {
            return 0.0;
        }
        let tip_s = Point3::new(pin.xy_m[0], pin.xy_m[1], tip_depth_s);
        let tip_c = Point3::from(rot_t * (tip_s.coords - face_centre));
        let engaged = (-tip_c.z - g.sleeve_chamfer_m).max(0.0);
        let play = g.sleeve_clearance_m + g.pin_tip_round_m;
        if tip_c.z < 0.0 {
            let e = Vector3::new(tip_c.x - pin.xy_m[0], tip_c.y - pin.xy_m[1], 0.0);
            let off = e.norm();
            let in_chamfer = tip_c.z > -g.sleeve_chamfer_m;
            let widen = if in_chamfer {
                g.sleeve_chamfer_m + tip_c.z
            } else {
                0.0
            };
            let e_hat = if off > 0.0 { e / off } else { Vector3::x() };
            if off > play + g.sleeve_chamfer_m && -tip_c.z < 2.0 * g.sleeve_chamfer_m {
                // Missed the sleeve's mouth: the tip stubs on the plug face.
                out.push(Contact {
                    feature: ContactFeature::PinTip(i),
                    point_s: tip_s,
                    normal_s: rot * -Vector3::z(),
                    depth_m: -tip_c.z,
                });
            } else if off > play + widen {
                let d = off - (play + widen);
                // Pushes the sleeve towards the pin; on the chamfer also back out.
                let (n_c, depth) = if in_chamfer {
                    ((e_hat - Vector3::z()) * COS_45, d * COS_45)
                } else {
                    (e_hat, d)
                };
                out.push(Contact {
                    feature: ContactFeature::PinTip(i),
                    point_s: tip_s,
                    normal_s: rot * n_c,
                    depth_m: depth,
                });
            }
        }
        // The sleeve's mouth (bottom of its chamfer) against the pin's body.
        let mouth_c = Vector3::new(pin.xy_m[0], pin.xy_m[1], -g.sleeve_chamfer_m);
        let mouth_s = Point3::from(rot * mouth_c + face_centre);
        if mouth_s.z > tip_depth_s + g.pin_tip_round_m && mouth_s.z < g.depth_m {
            let e = Vector3::new(mouth_s.x - pin.xy_m[0], mouth_s.y - pin.xy_m[1], 0.0);
            let off = e.norm();
            if off > g.sleeve_clearance_m && off > 0.0 {
                out.push(Contact {
                    feature: ContactFeature::SleeveMouth(i),
                    point_s: mouth_s,
                    normal_s: -e / off,
                    depth_m: off - g.sleeve_clearance_m,
                });
            }
        }
        engaged
    }
}

fn index_u8(i: usize) -> u8 {
    u8::try_from(i).unwrap_or(u8::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    fn pose(x: f64, y: f64, z: f64, rx: f64, ry: f64) -> Pose<Socket, Charger> {
        Pose::from_isometry(Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(rx, ry, 0.0),
        ))
    }

    #[test]
    fn aligned_plug_touches_nothing_until_the_floor() {
        let model = ContactModel::new(Type2Geometry::default());
        let mut out = Vec::new();
        for depth_mm in [-5.0, 0.0, 1.0, 10.0, 20.0, 34.7] {
            model.contacts(
                &pose(0.0, 0.0, depth_mm * 1e-3, 0.0, 0.0),
                &mut out,
                &mut [0.0; 7],
            );
            assert!(out.is_empty(), "{depth_mm} mm: {out:?}");
        }
        model.contacts(&pose(0.0, 0.0, 0.0350, 0.0, 0.0), &mut out, &mut [0.0; 7]);
        assert!(!out.is_empty());
        for c in &out {
            assert!((c.normal_s - -Vector3::z()).norm() < 1e-12, "{c:?}");
            assert!((c.depth_m - 0.0002).abs() < 1e-9);
        }
    }

    #[test]
    fn offset_plug_meets_the_chamfer_and_is_pushed_inwards_and_back() {
        let model = ContactModel::new(Type2Geometry::default());
        let mut out = Vec::new();
        // 2 mm off in +x, 2 mm in: the rim's +x side (at r = 29.0 mm) is 0.5 mm into the
        // chamfer (28.5 mm wide there).
        model.contacts(&pose(0.002, 0.0, 0.002, 0.0, 0.0), &mut out, &mut [0.0; 7]);
        assert!(!out.is_empty());
        for c in &out {
            assert!(c.normal_s.x < 0.0 && c.normal_s.z < 0.0, "{c:?}");
            assert!(c.point_s.x > 0.0);
        }
    }

    #[test]
    fn tilted_plug_deep_in_makes_two_point_contact() {
        let model = ContactModel::new(Type2Geometry::default());
        let mut out = Vec::new();
        // 20 mm in, tilted 5° about y and 0.8 mm off in +x: the rim's +x side reaches
        // 0.8 + 27·cos 5° = 27.7 mm > 27.5 mm (the tip on the +x wall), and 17 mm further
        // back, at the mouth edge, the nose axis is at 0.8 − 17·sin 5° = −0.68 mm, so the
        // nose's −x side presses on the edge: two-point contact.
        model.contacts(
            &pose(0.0008, 0.0, 0.020, 0.0, 5f64.to_radians()),
            &mut out,
            &mut [0.0; 7],
        );
        let rim = out
            .iter()
            .any(|c| matches!(c.feature, ContactFeature::Rim(_)));
        let edge = out
            .iter()
            .any(|c| matches!(c.feature, ContactFeature::Edge(_)));
        assert!(rim && edge, "{out:?}");
        // The two push the plug laterally in opposite directions: a couple that rights it.
        let fx_rim: f64 = out
            .iter()
            .filter(|c| matches!(c.feature, ContactFeature::Rim(_)))
            .map(|c| c.normal_s.x * c.depth_m)
            .sum();
        let fx_edge: f64 = out
            .iter()
            .filter(|c| matches!(c.feature, ContactFeature::Edge(_)))
            .map(|c| c.normal_s.x * c.depth_m)
            .sum();
        assert!(fx_rim * fx_edge < 0.0, "rim {fx_rim}, edge {fx_edge}");
    }

    #[test]
    fn yawed_plug_is_stopped_by_the_flat() {
        let model = ContactModel::new(Type2Geometry::default());
        let mut out = Vec::new();
        let yawed = Pose::from_isometry(Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.010),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 5f64.to_radians()),
        ));
        model.contacts(&yawed, &mut out, &mut [0.0; 7]);
        assert!(!out.is_empty(), "a 5° yaw must bind on the flat");
    }

    #[test]
    fn pins_engage_at_their_depths_and_catch_misalignment() {
        let g = Type2Geometry::default();
        let model = ContactModel::new(g.clone());
        let pe = g.pins[3];
        assert_eq!(pe.name, PinName::Pe);
        let engaged = |z: f64| {
            let mut e = [0.0; 7];
            model.contacts(&pose(0.0, 0.0, z, 0.0, 0.0), &mut Vec::new(), &mut e);
            e[3]
        };
        // PE reaches the face at 12 mm, then 1 mm of sleeve chamfer before the grip.
        assert!(engaged(0.011).abs() < 1e-12);
        assert!((engaged(0.020) - 0.007).abs() < 1e-9);
        // 0.4 mm of lateral offset fits in the cavity (0.5 mm) but not in the
        // sleeves (0.15 mm) once the pins are in.
        let mut out = Vec::new();
        model.contacts(&pose(0.0004, 0.0, 0.020, 0.0, 0.0), &mut out, &mut [0.0; 7]);
        assert!(
            out.iter().all(|c| matches!(
                c.feature,
                ContactFeature::SleeveMouth(_) | ContactFeature::PinTip(_)
            )),
            "{out:?}"
        );
        assert!(out.iter().any(|c| c.normal_s.x < 0.0));
    }

    #[test]
    fn a_centred_plug_is_clear_of_the_walls_and_a_pressed_one_is_not() {
        let model = ContactModel::new(Type2Geometry::default());
        let at = |x: f64, z: f64| {
            let iso = Isometry3::translation(x, 0.0, z);
            model.clear_of_walls(
                &iso.rotation.to_rotation_matrix().into_inner(),
                &iso.translation.vector,
            )
        };
        assert_eq!(at(0.0, 0.010), (true, true));
        assert_eq!(
            at(0.0006, 0.010),
            (false, false),
            "0.6 mm off: past the 0.5 mm clearance"
        );
    }

    proptest::proptest! {
        /// The wall bounds that let the common case skip the per-point tests never skip
        /// a point that touches.
        #[test]
        fn clear_of_walls_never_hides_a_contact(
            x_mm in -3.0f64..3.0, y_mm in -3.0f64..3.0, z_mm in -2.0f64..36.0,
            rx_deg in -6.0f64..6.0, ry_deg in -6.0f64..6.0, yaw_deg in -6.0f64..6.0,
        ) {
            let model = ContactModel::new(Type2Geometry::default());
            let iso = Isometry3::from_parts(
                Translation3::new(x_mm * 1e-3, y_mm * 1e-3, z_mm * 1e-3),
                UnitQuaternion::from_euler_angles(
                    rx_deg.to_radians(), ry_deg.to_radians(), yaw_deg.to_radians()),
            );
            let rot = iso.rotation.to_rotation_matrix().into_inner();
            let t = iso.translation.vector;
            let (rim_clear, edge_clear) = model.clear_of_walls(&rot, &t);
            if rim_clear {
                for p_c in &model.rim_c {
                    let p_s = Point3::from(rot * p_c.coords + t);
                    proptest::prop_assert!(model.rim_against_cavity(&p_s).is_none());
                }
            }
            if edge_clear && t.z > 0.0 {
                for q_s in &model.edge_s {
                    let q_c = Point3::from(rot.transpose() * (q_s.coords - t));
                    proptest::prop_assert!(model.edge_against_nose(&q_c).is_none());
                }
            }
        }
    }

    #[test]
    fn latch_detent_is_conservative_and_holds_by_its_ratio() {
        for ratio in [1.0, 2.5, 6.0] {
            let g = Type2Geometry {
                latch_pull_ratio: ratio,
                ..Type2Geometry::default()
            };
            let n = 30_000;
            let (a, b) = (0.030, 0.0345);
            let h = (b - a) / f64::from(n);
            let forces: Vec<f64> = (0..n)
                .map(|i| g.latch_force_n(a + (f64::from(i) + 0.5) * h))
                .collect();
            let work: f64 = forces.iter().map(|f| f * h).sum();
            assert!(work.abs() < 1e-6, "ratio {ratio}: net work {work} J");
            // It resists going in first, with its force; then holds the plug with the
            // ratio times that.
            assert!(g.latch_force_n(g.depth_m - 0.0035) < 0.0);
            let most_out = forces.iter().copied().fold(0.0, f64::min);
            let most_in = forces.iter().copied().fold(0.0, f64::max);
            assert!(
                (most_out + g.latch_force_n).abs() < 1e-3,
                "ratio {ratio}: {most_out}"
            );
            assert!(
                (most_in - ratio * g.latch_force_n).abs() < 1e-3 * ratio,
                "ratio {ratio}: {most_in}"
            );
        }
    }
}
