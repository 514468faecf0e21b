//! The robot as built, computed from a [`RobotParams`]: three triangular
//! sections with nine legs and twelve two-rod actuators forming two Stewart
//! platforms (section 2 of the paper; docs/design.md, "The robot").
//!
//! Pure geometry in f64, shared by the simulation and the `/robot` record.
//!
//! Layout: x forward, y left, z up. The sections stand in the y-z plane at
//! x = +spacing (front), 0 (centre) and -spacing (back), each resting on its
//! two lower feet. Each Stewart platform connects anchor pairs near the
//! corners of an edge section to anchor pairs towards the edges of the centre
//! section (rotated 60 degrees), so that all twelve actuators have the same
//! contracted length and no two of them cross.

use glam::{DQuat, DVec3};
use nonaped_schemas::contract::{ACTUATOR_COUNT, FOOT_COUNT, FOOT_NAMES};
use nonaped_schemas::proto;

use nonaped_schemas::params::RobotParams;

/// Number of rigid bodies: three sections and 24 rods (the paper's 27 parts).
pub const BODY_COUNT: usize = 27;
/// Number of sections.
pub const SECTION_COUNT: usize = 3;
/// Section names, front to back; also their frame names on `/tf`.
pub const SECTION_NAMES: [&str; SECTION_COUNT] = ["front", "center", "back"];
/// Index of the front section, which carries the marker.
pub const FRONT: usize = 0;
/// Index of the centre section.
pub const CENTER: usize = 1;
/// Index of the back section.
pub const BACK: usize = 2;

/// One section's frame, legs and feet, in the section's own frame (origin at
/// the centroid of its foot triangle).
#[derive(Debug, Clone)]
pub struct SectionModel {
    pub name: &'static str,
    pub mass_kg: f64,
    pub rest_position_m: DVec3,
    /// Foot centres: left lower, right lower, upper.
    pub feet_m: [DVec3; 3],
    /// Frame corners, the inner ends of the legs.
    pub corners_m: [DVec3; 3],
    /// Payload sphere (centre section only): mass.
    pub payload_kg: f64,
}

/// One actuator: two rods joined by a prismatic joint, ball-jointed to a
/// forward section `a` and a rearward section `b`.
#[derive(Debug, Clone)]
pub struct ActuatorModel {
    pub name: String,
    pub section_a: usize,
    pub section_b: usize,
    /// Anchor in section a's frame.
    pub anchor_a_m: DVec3,
    /// Anchor in section b's frame.
    pub anchor_b_m: DVec3,
    /// Body index of the rod ball-jointed to section a (the cylinder).
    pub rod_a: usize,
    /// Body index of the rod ball-jointed to section b (the piston rod).
    pub rod_b: usize,
    /// Distance between the anchors at rest, all pistons contracted.
    pub contracted_length_m: f64,
    /// Unit vector from anchor a to anchor b at rest, world frame.
    pub rest_axis: DVec3,
    /// World position of anchor a at rest.
    pub rest_anchor_a_m: DVec3,
    /// World position of anchor b at rest.
    pub rest_anchor_b_m: DVec3,
    /// Length of each rod's capsule segment.
    pub rod_length_m: f64,
}

/// The whole robot.
#[derive(Debug, Clone)]
pub struct RobotModel {
    pub params: RobotParams,
    pub sections: [SectionModel; SECTION_COUNT],
    pub actuators: Vec<ActuatorModel>,
    /// Marker position in the front section's frame.
    pub marker_m: DVec3,
}

/// Foot `i` (record order LF RF LC RC LB RB UF UC UB) as (section, index in
/// [`SectionModel::feet_m`]).
pub fn foot_location(foot: usize) -> (usize, usize) {
    if foot < 6 {
        (foot / 2, foot % 2)
    } else {
        (foot - 6, 2)
    }
}

/// Body index of a rod: actuator k's rods are bodies 3 + 2k (at section a) and 4 + 2k.
pub fn rod_body(actuator: usize, end_b: bool) -> usize {
    SECTION_COUNT + 2 * actuator + usize::from(end_b)
}

/// Frame name of body `i`: the section names, then `actuator{k}_cylinder` /
/// `actuator{k}_rod` (k from 1, as valves are numbered in the paper).
pub fn body_name(body: usize) -> String {
    if body < SECTION_COUNT {
        SECTION_NAMES[body].to_owned()
    } else {
        let rod = body - SECTION_COUNT;
        let k = rod / 2 + 1;
        if rod.is_multiple_of(2) {
            format!("actuator{k}_cylinder")
        } else {
            format!("actuator{k}_rod")
        }
    }
}

impl RobotModel {
    /// Builds the robot from a validated parameter set.
    pub fn new(params: &RobotParams) -> RobotModel {
        let g = &params.geometry;
        let m = &params.mass;
        let (feet_local, corners_local, centroid_z) = section_frame(params);
        let xs = [g.section_spacing_m, 0.0, -g.section_spacing_m];
        let sections: [SectionModel; SECTION_COUNT] = std::array::from_fn(|s| SectionModel {
            name: SECTION_NAMES[s],
            mass_kg: if s == CENTER {
                m.center_section_kg
            } else {
                m.edge_section_kg
            },
            rest_position_m: DVec3::new(xs[s], 0.0, centroid_z),
            feet_m: feet_local,
            corners_m: corners_local,
            payload_kg: if s == CENTER { m.payload_kg } else { 0.0 },
        });
        let actuators = actuators(params, &sections);
        let upper_foot = feet_local[2];
        let marker_m = DVec3::new(
            upper_foot.x,
            upper_foot.y,
            upper_foot.z + g.foot_radius_m + g.marker_radius_m,
        );
        RobotModel {
            params: params.clone(),
            sections,
            actuators,
            marker_m,
        }
    }

    /// Sum of all body masses.
    pub fn total_mass_kg(&self) -> f64 {
        let sections: f64 = self.sections.iter().map(|s| s.mass_kg).sum();
        sections + self.actuators.len() as f64 * self.params.mass.actuator_kg
    }

    /// Mass of one rod.
    pub fn rod_mass_kg(&self) -> f64 {
        self.params.mass.actuator_kg / 2.0
    }

    /// Rotation taking the body x axis onto actuator `k`'s rest axis.
    pub fn rod_rest_rotation(&self, k: usize) -> DQuat {
        DQuat::from_rotation_arc(DVec3::X, self.actuators[k].rest_axis)
    }

    /// The `/robot` description of the robot as built.
    pub fn description(&self) -> proto::RobotDescription {
        let g = &self.params.geometry;
        let mut bodies: Vec<proto::Body> =
            (0..SECTION_COUNT).map(|s| self.section_body(s)).collect();
        for k in 0..self.actuators.len() {
            bodies.extend(self.rod_bodies(k));
        }
        let feet = (0..FOOT_COUNT)
            .map(|foot| {
                let (section, index) = foot_location(foot);
                proto::Foot {
                    name: FOOT_NAMES[foot].to_owned(),
                    body_index: section as u32,
                    position_m: Some(self.sections[section].feet_m[index].into()),
                    radius_m: g.foot_radius_m,
                }
            })
            .collect();
        let actuators = self
            .actuators
            .iter()
            .enumerate()
            .map(|(k, a)| proto::Actuator {
                index: k as u32,
                section_a: a.section_a as u32,
                anchor_a_m: Some(a.anchor_a_m.into()),
                section_b: a.section_b as u32,
                anchor_b_m: Some(a.anchor_b_m.into()),
                rod_a: a.rod_a as u32,
                rod_b: a.rod_b as u32,
                contracted_length_m: a.contracted_length_m,
                stroke_m: self.params.actuator.stroke_m,
                push_force_n: self.params.actuator.push_force_n,
                pull_force_n: self.params.actuator.pull_force_n,
                name: a.name.clone(),
            })
            .collect();
        proto::RobotDescription {
            name: "nonaped".to_owned(),
            bodies,
            feet,
            actuators,
            marker: Some(proto::Marker {
                body_index: FRONT as u32,
                position_m: Some(self.marker_m.into()),
                radius_m: g.marker_radius_m,
            }),
            total_mass_kg: self.total_mass_kg(),
            ground_friction: self.params.contact.ground_friction,
        }
    }

    /// Section `s` as a body: per corner a frame tube, a leg and a foot,
    /// the payload of the centre section and the marker of the front one.
    fn section_body(&self, s: usize) -> proto::Body {
        let g = &self.params.geometry;
        let section = &self.sections[s];
        let mut shapes = Vec::new();
        for (i, corner) in section.corners_m.iter().enumerate() {
            let next = section.corners_m[(i + 1) % 3];
            shapes.push(capsule(*corner, next, g.frame_tube_radius_m));
            shapes.push(capsule(*corner, section.feet_m[i], g.frame_tube_radius_m));
            shapes.push(sphere(section.feet_m[i], g.foot_radius_m));
        }
        if section.payload_kg > 0.0 {
            shapes.push(sphere(DVec3::ZERO, g.payload_radius_m));
        }
        if s == FRONT {
            shapes.push(sphere(self.marker_m, g.marker_radius_m));
        }
        proto::Body {
            name: body_name(s),
            kind: proto::BodyKind::Section as i32,
            mass_kg: section.mass_kg,
            shapes,
            rest_position_m: Some(section.rest_position_m.into()),
            rest_rotation: Some(quaternion(DQuat::IDENTITY)),
        }
    }

    /// Actuator `k`'s cylinder and piston rod as bodies, each a capsule
    /// from its anchor along the actuator.
    fn rod_bodies(&self, k: usize) -> [proto::Body; 2] {
        let actuator = &self.actuators[k];
        let rotation = quaternion(self.rod_rest_rotation(k));
        let length = actuator.rod_length_m;
        let body = |end_b: bool, origin: DVec3, tip: f64| proto::Body {
            name: body_name(rod_body(k, end_b)),
            kind: proto::BodyKind::Rod as i32,
            mass_kg: self.rod_mass_kg(),
            shapes: vec![capsule(
                DVec3::ZERO,
                DVec3::new(tip, 0.0, 0.0),
                self.params.geometry.rod_radius_m,
            )],
            rest_position_m: Some(origin.into()),
            rest_rotation: Some(rotation),
        };
        [
            body(false, actuator.rest_anchor_a_m, length),
            body(true, actuator.rest_anchor_b_m, -length),
        ]
    }
}

fn quaternion(q: DQuat) -> proto::Quaternion {
    proto::Quaternion {
        x: q.x,
        y: q.y,
        z: q.z,
        w: q.w,
    }
}

fn capsule(a: DVec3, b: DVec3, radius_m: f64) -> proto::Shape {
    proto::Shape {
        kind: proto::ShapeKind::Capsule as i32,
        a_m: Some(a.into()),
        b_m: Some(b.into()),
        radius_m,
    }
}

fn sphere(center: DVec3, radius_m: f64) -> proto::Shape {
    proto::Shape {
        kind: proto::ShapeKind::Sphere as i32,
        a_m: Some(center.into()),
        b_m: Some(center.into()),
        radius_m,
    }
}

/// A section's feet and frame corners in its own frame (origin at the
/// centroid of its foot triangle), and that centroid's height at rest.
fn section_frame(params: &RobotParams) -> ([DVec3; 3], [DVec3; 3], f64) {
    let g = &params.geometry;
    let r = g.foot_radius_m;
    // Feet: the section's outer envelope is width x height (Table 1), the
    // feet spheres touch its corners.
    let half = g.section_width_m / 2.0 - r;
    let top = g.section_height_m - r;
    let centroid_z = (r + r + top) / 3.0;
    let feet = [
        DVec3::new(0.0, half, r - centroid_z),
        DVec3::new(0.0, -half, r - centroid_z),
        DVec3::new(0.0, 0.0, top - centroid_z),
    ];
    let corners = feet.map(|foot| {
        let length = foot.length();
        let shrink = (length - g.leg_length_m).max(0.0) / length;
        foot * shrink
    });
    (feet, corners, centroid_z)
}

/// The twelve actuators: per Stewart platform, per corner of the edge
/// section, the pair of actuators either side of it.
fn actuators(params: &RobotParams, sections: &[SectionModel; SECTION_COUNT]) -> Vec<ActuatorModel> {
    let g = &params.geometry;
    // Corner directions of a section, radians in the y-z plane: upper,
    // lower left, lower right (Fig. 1: the robot rests on a long side).
    let corner_angles = [90f64, 210.0, 330.0].map(f64::to_radians);
    let delta = g.anchor_pair_half_angle_rad;
    let sixty = 60f64.to_radians();
    let at = |radius: f64, angle: f64| DVec3::new(0.0, radius * angle.cos(), radius * angle.sin());
    let mut actuators = Vec::with_capacity(ACTUATOR_COUNT);
    // Platform 0: front (corner anchors) to centre (edge anchors);
    // platform 1: centre (edge anchors) to back (corner anchors).
    for (platform, (section_a, section_b)) in
        [(FRONT, CENTER), (CENTER, BACK)].into_iter().enumerate()
    {
        for (i, &theta) in corner_angles.iter().enumerate() {
            for side in [1.0f64, -1.0] {
                let corner = at(g.corner_anchor_radius_m, theta + side * delta);
                let edge = at(g.edge_anchor_radius_m, theta + side * (sixty - delta));
                let anchors = if platform == 0 {
                    [corner, edge]
                } else {
                    [edge, corner]
                };
                let side_name = if side > 0.0 { "ccw" } else { "cw" };
                let corner_name = ["upper", "left", "right"][i];
                let name = format!(
                    "{}-{} {corner_name} {side_name}",
                    SECTION_NAMES[section_a], SECTION_NAMES[section_b]
                );
                let k = actuators.len();
                actuators.push(actuator(
                    params,
                    sections,
                    k,
                    name,
                    [section_a, section_b],
                    anchors,
                ));
            }
        }
    }
    actuators
}

/// Actuator `k` between the anchors `anchor_a` of section `section_a` and
/// `anchor_b` of section `section_b`, at rest.
fn actuator(
    params: &RobotParams,
    sections: &[SectionModel; SECTION_COUNT],
    k: usize,
    name: String,
    [section_a, section_b]: [usize; 2],
    [anchor_a, anchor_b]: [DVec3; 2],
) -> ActuatorModel {
    let world_a = sections[section_a].rest_position_m + anchor_a;
    let world_b = sections[section_b].rest_position_m + anchor_b;
    let span = world_b - world_a;
    let length = span.length();
    ActuatorModel {
        name,
        section_a,
        section_b,
        anchor_a_m: anchor_a,
        anchor_b_m: anchor_b,
        rod_a: rod_body(k, false),
        rod_b: rod_body(k, true),
        contracted_length_m: length,
        rest_axis: span * (1.0 / length),
        rest_anchor_a_m: world_a,
        rest_anchor_b_m: world_b,
        // Cylinder and piston rod overlap by a tenth of the contracted
        // length at full stroke.
        rod_length_m: 0.55 * (length + params.actuator.stroke_m),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> RobotModel {
        RobotModel::new(&RobotParams::default())
    }

    #[test]
    fn masses_add_up_to_table_1_total() {
        let total = model().total_mass_kg();
        assert!((total - 8.97).abs() < 1e-9, "total {total} kg");
        let description = model().description();
        let bodies: f64 = description.bodies.iter().map(|b| b.mass_kg).sum();
        assert!((bodies - 8.97).abs() < 1e-9, "bodies sum to {bodies} kg");
        assert_eq!(description.bodies.len(), 27);
    }

    #[test]
    fn overall_dimensions_match_table_1_with_pistons_contracted() {
        let model = model();
        let r = model.params.geometry.foot_radius_m;
        let (mut min, mut max) = ([f64::MAX; 3], [f64::MIN; 3]);
        for section in &model.sections {
            for foot in section.feet_m {
                let p = (section.rest_position_m + foot).to_array();
                for axis in 0..3 {
                    min[axis] = min[axis].min(p[axis] - r);
                    max[axis] = max[axis].max(p[axis] + r);
                }
            }
        }
        let size: Vec<f64> = (0..3).map(|axis| max[axis] - min[axis]).collect();
        assert!((size[0] - 0.724).abs() < 1e-9, "length {}", size[0]);
        assert!((size[1] - 0.724).abs() < 1e-9, "width {}", size[1]);
        assert!((size[2] - 0.635).abs() < 1e-9, "height {}", size[2]);
        assert!(min[2].abs() < 1e-12, "lower feet rest on the ground");
    }

    #[test]
    fn all_actuators_share_one_contracted_length_and_stroke_is_a_fifth_of_full_length() {
        let model = model();
        let first = model.actuators[0].contracted_length_m;
        for actuator in &model.actuators {
            assert!((actuator.contracted_length_m - first).abs() < 1e-9);
        }
        // Section 2: actuators extend up to 20 % of their full length.
        let fraction = 0.1 / (first + 0.1);
        assert!(
            (0.15..0.25).contains(&fraction),
            "stroke is {fraction} of full length"
        );
    }

    #[test]
    fn each_section_anchor_is_used_by_exactly_one_actuator_per_platform() {
        let model = model();
        for platform in model.actuators.chunks(6) {
            for end in [0, 1] {
                let mut anchors: Vec<[f64; 3]> = platform
                    .iter()
                    .map(|a| if end == 0 { a.anchor_a_m } else { a.anchor_b_m })
                    .map(|p| p.to_array())
                    .collect();
                anchors.sort_by(|p, q| p.partial_cmp(q).expect("finite"));
                anchors.dedup_by(|p, q| DVec3::from(*p).distance(DVec3::from(*q)) < 1e-9);
                assert_eq!(anchors.len(), 6);
            }
        }
    }

    #[test]
    fn rod_rotation_maps_x_onto_the_actuator_axis() {
        let model = model();
        for k in 0..12 {
            let [x, y, z, w] = model.rod_rest_rotation(k).to_array();
            // Rotate (1, 0, 0) by the quaternion, as its rotation matrix's first column.
            let rotated = DVec3::new(
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y + w * z),
                2.0 * (x * z - w * y),
            );
            let axis = model.actuators[k].rest_axis;
            assert!(rotated.distance(axis) < 1e-9, "actuator {k}");
        }
    }
}
