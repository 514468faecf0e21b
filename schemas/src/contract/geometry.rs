//! The robot as built (`/robot`) placed by its poses: its bodies' frame
//! names, and its feet, actuator anchors and marker in the world.

use glam::{DVec2, DVec3};

use super::dvec3;
use super::sample::timestamp;
use super::{Pose, PoseGrid, StepSample, WORLD_FRAME};
use crate::foxglove_messages as fox;
use crate::proto;

/// A point fixed in a body: (body index, position in the body's frame).
type Fixed = (usize, DVec3);

/// The parts of a robot that analyses and views place in the world, each
/// fixed in one body, and the names of the bodies' frames on `/tf`.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotGeometry {
    frames: Vec<String>,
    sections: Vec<usize>,
    /// The sections and the bodies the feet, anchors and marker are fixed in.
    parts: Vec<usize>,
    /// Per foot of the description.
    feet: Vec<Option<Fixed>>,
    /// Per actuator: both anchors.
    actuators: Vec<Option<[Fixed; 2]>>,
    marker: Option<Fixed>,
}

impl RobotGeometry {
    /// The geometry of a robot description. Parts fixed in a body the
    /// description does not have are left out.
    pub fn new(robot: &proto::RobotDescription) -> RobotGeometry {
        let bodies = robot.bodies.len();
        let fixed = |body: u32, p: Option<&proto::Vector3>| {
            let body = body as usize;
            (body < bodies).then(|| (body, dvec3(p)))
        };
        let mut geometry = RobotGeometry {
            frames: robot.bodies.iter().map(|b| b.name.clone()).collect(),
            sections: robot
                .bodies
                .iter()
                .enumerate()
                .filter(|(_, b)| b.kind() == proto::BodyKind::Section)
                .map(|(i, _)| i)
                .collect(),
            parts: Vec::new(),
            feet: robot
                .feet
                .iter()
                .map(|f| fixed(f.body_index, f.position_m.as_ref()))
                .collect(),
            actuators: robot
                .actuators
                .iter()
                .map(|a| {
                    Some([
                        fixed(a.section_a, a.anchor_a_m.as_ref())?,
                        fixed(a.section_b, a.anchor_b_m.as_ref())?,
                    ])
                })
                .collect(),
            marker: robot
                .marker
                .as_ref()
                .and_then(|m| fixed(m.body_index, m.position_m.as_ref())),
        };
        let mut parts: Vec<usize> = geometry.sections.clone();
        parts.extend(geometry.feet.iter().flatten().map(|&(body, _)| body));
        parts.extend(
            geometry
                .actuators
                .iter()
                .flatten()
                .flatten()
                .map(|&(b, _)| b),
        );
        parts.extend(geometry.marker.map(|(body, _)| body));
        parts.sort_unstable();
        parts.dedup();
        geometry.parts = parts;
        geometry
    }

    /// The bodies' frame names (the child frames on `/tf`, the URDF's
    /// links), in `/robot` order.
    pub fn frames(&self) -> &[String] {
        &self.frames
    }

    /// Indices of the section bodies.
    pub fn sections(&self) -> &[usize] {
        &self.sections
    }

    /// Indices of the bodies whose poses place everything this geometry
    /// draws or measures: the sections, and the bodies the feet, actuator
    /// anchors and marker are fixed in.
    pub fn parts(&self) -> &[usize] {
        &self.parts
    }

    /// Foot `i` (order of `/robot`'s feet) in the world, placed by `poses`
    /// (one per body, in `/robot` order).
    pub fn foot(&self, poses: &[Option<Pose>], i: usize) -> Option<DVec3> {
        place(poses, (*self.feet.get(i)?)?)
    }

    /// The body foot `i` is fixed in.
    pub fn foot_body(&self, i: usize) -> Option<usize> {
        self.feet.get(i).copied().flatten().map(|(body, _)| body)
    }

    /// Both anchors of actuator `k` in the world.
    pub fn actuator(&self, poses: &[Option<Pose>], k: usize) -> Option<[DVec3; 2]> {
        let [a, b] = (*self.actuators.get(k)?)?;
        Some([place(poses, a)?, place(poses, b)?])
    }

    /// The marker in the world.
    pub fn marker(&self, poses: &[Option<Pose>]) -> Option<DVec3> {
        place(poses, self.marker?)
    }

    /// Ground positions (x, y) of the feet whose bit is set in `bits`.
    pub fn touching_feet_xy(&self, poses: &[Option<Pose>], bits: u16) -> Vec<DVec2> {
        (0..self.feet.len())
            .filter(|i| bits >> i & 1 == 1)
            .filter_map(|i| self.foot(poses, i))
            .map(|p| p.truncate())
            .collect()
    }

    /// `/robot/points` of a sample with poses: the feet (green touching,
    /// grey lifted), the marker (red) and the centre of mass (yellow), in
    /// `world`, on the poses' `grid`, for raw playback. `None` without
    /// poses.
    pub fn points_message(
        &self,
        sample: &StepSample,
        grid: PoseGrid,
        log_time_ns: u64,
    ) -> Option<fox::PointCloud> {
        use fox::packed_element_field::NumericType;
        if sample.body_poses.is_empty() {
            return None;
        }
        let mut data = Vec::with_capacity(16 * (self.feet.len() + 2));
        let mut push = |p: DVec3, rgba: [u8; 4]| {
            for c in grid.position(p).to_array() {
                data.extend_from_slice(&(c as f32).to_le_bytes());
            }
            data.extend_from_slice(&rgba);
        };
        for (i, &touching) in sample.foot_contact.iter().enumerate() {
            let Some(foot) = self.foot(&sample.body_poses, i) else {
                continue;
            };
            let rgba = if touching {
                [40, 200, 60, 255]
            } else {
                [150, 150, 150, 255]
            };
            push(foot, rgba);
        }
        push(sample.marker_m, [230, 30, 30, 255]);
        push(sample.center_of_mass_m, [250, 210, 20, 255]);
        let field = |name: &str, offset: u32, kind: NumericType| fox::PackedElementField {
            name: name.to_owned(),
            offset,
            r#type: kind as i32,
        };
        Some(fox::PointCloud {
            timestamp: Some(timestamp(log_time_ns)),
            frame_id: WORLD_FRAME.to_owned(),
            pose: Some(fox::Pose {
                position: Some(fox::Vector3 {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                }),
                // A zero quaternion blanks Rerun's 3D view: always a unit one.
                orientation: Some(fox::Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                }),
            }),
            point_stride: 16,
            fields: vec![
                field("x", 0, NumericType::Float32),
                field("y", 4, NumericType::Float32),
                field("z", 8, NumericType::Float32),
                field("red", 12, NumericType::Uint8),
                field("green", 13, NumericType::Uint8),
                field("blue", 14, NumericType::Uint8),
                field("alpha", 15, NumericType::Uint8),
            ],
            data: data.into(),
        })
    }
}

fn place(poses: &[Option<Pose>], (body, p): Fixed) -> Option<DVec3> {
    Some(poses.get(body).copied().flatten()?.apply(p))
}

/// Every body of `robot` at rest, as built.
fn rest_poses(robot: &proto::RobotDescription) -> Vec<Option<Pose>> {
    robot
        .bodies
        .iter()
        .map(|b| {
            let rotation = b.rest_rotation.as_ref().map_or(glam::DQuat::IDENTITY, |q| {
                glam::DQuat::from_xyzw(q.x, q.y, q.z, q.w)
            });
            Some(Pose {
                translation_m: dvec3(b.rest_position_m.as_ref()),
                rotation,
            })
        })
        .collect()
}

/// How far `robot` reaches from its marker in the ground plane: the
/// farthest foot from the marker at rest (its centre's distance plus its
/// radius), and a stroke more for each joint between the sections in a
/// row (a Stewart platform extended at most a stroke). With the marker
/// within this distance of a wall, the robot may have touched it. `None`
/// for a description without a marker or feet.
pub fn reach_from_marker_m(robot: &proto::RobotDescription) -> Option<f64> {
    let geometry = RobotGeometry::new(robot);
    let poses = rest_poses(robot);
    let marker = geometry.marker(&poses)?.truncate();
    let farthest = robot
        .feet
        .iter()
        .enumerate()
        .filter_map(|(i, foot)| {
            let at = geometry.foot(&poses, i)?.truncate();
            Some(at.distance(marker) + foot.radius_m.max(0.0))
        })
        .reduce(f64::max)?;
    let stroke = robot
        .actuators
        .iter()
        .map(|a| a.stroke_m.max(0.0))
        .fold(0.0, f64::max);
    let joints = geometry.sections().len().saturating_sub(1) as f64;
    Some(farthest + joints * stroke)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DQuat;

    fn description() -> proto::RobotDescription {
        let v = |x, y, z| Some(proto::Vector3 { x, y, z });
        proto::RobotDescription {
            bodies: vec![
                proto::Body {
                    name: "front".into(),
                    kind: proto::BodyKind::Section as i32,
                    ..Default::default()
                },
                proto::Body {
                    name: "rod".into(),
                    kind: proto::BodyKind::Rod as i32,
                    ..Default::default()
                },
            ],
            feet: vec![
                proto::Foot {
                    body_index: 0,
                    position_m: v(0.0, 0.5, 0.0),
                    ..Default::default()
                },
                proto::Foot {
                    body_index: 7,
                    ..Default::default()
                },
            ],
            actuators: vec![proto::Actuator {
                section_a: 0,
                anchor_a_m: v(1.0, 0.0, 0.0),
                section_b: 1,
                anchor_b_m: v(0.0, 0.0, 1.0),
                ..Default::default()
            }],
            marker: Some(proto::Marker {
                body_index: 0,
                position_m: v(0.0, 0.0, 0.1),
                radius_m: 0.02,
            }),
            ..Default::default()
        }
    }

    #[test]
    fn parts_are_placed_by_the_pose_of_their_body() {
        let geometry = RobotGeometry::new(&description());
        assert_eq!(geometry.frames(), ["front", "rod"]);
        assert_eq!(geometry.sections(), [0]);
        assert_eq!(geometry.parts(), [0, 1]);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        // Front: a quarter turn about z, 2 m forward; rod: where it is.
        let poses = [
            Some(Pose {
                translation_m: DVec3::new(2.0, 0.0, 0.0),
                rotation: DQuat::from_xyzw(0.0, 0.0, h, h),
            }),
            Some(Pose {
                translation_m: DVec3::ZERO,
                rotation: DQuat::IDENTITY,
            }),
        ];
        let near = |a: Option<DVec3>, b: DVec3| a.is_some_and(|a| a.distance(b) < 1e-12);
        assert!(near(geometry.foot(&poses, 0), DVec3::new(1.5, 0.0, 0.0)));
        // A foot of a body the description does not have is left out.
        assert_eq!(geometry.foot(&poses, 1), None);
        let [a, b] = geometry.actuator(&poses, 0).expect("both anchors");
        assert!(near(Some(a), DVec3::new(2.0, 1.0, 0.0)) && near(Some(b), DVec3::Z));
        assert!(near(geometry.marker(&poses), DVec3::new(2.0, 0.0, 0.1)));
        assert_eq!(geometry.touching_feet_xy(&poses, 0b11).len(), 1);
        assert_eq!(geometry.touching_feet_xy(&poses, 0b10).len(), 0);
        assert_eq!(geometry.foot(&poses[..0], 0), None);
        assert_eq!(geometry.foot(&[None, poses[1]], 0), None);
    }

    #[test]
    fn the_reach_from_the_marker_is_the_farthest_foot_at_rest_and_a_stroke_a_joint() {
        let v = |x, y, z| Some(proto::Vector3 { x, y, z });
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let section = |name: &str, x: f64, turned: bool| proto::Body {
            name: name.into(),
            kind: proto::BodyKind::Section as i32,
            rest_position_m: v(x, 0.0, 0.0),
            // A quarter turn about z: the body's +x is the world's +y.
            rest_rotation: Some(if turned {
                proto::Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: h,
                    w: h,
                }
            } else {
                proto::Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                }
            }),
            ..Default::default()
        };
        let foot = |body_index, x, radius_m| proto::Foot {
            body_index,
            position_m: v(x, 0.0, 0.0),
            radius_m,
            ..Default::default()
        };
        let robot = proto::RobotDescription {
            bodies: vec![section("front", 1.0, false), section("back", -1.0, true)],
            // The marker above the front section's origin, (1, 0) on the
            // ground; the back section's foot 0.5 along its x, the world's
            // y: (−1, 0.5), √(4 + 0.25) m from the marker, and its 0.05 m.
            feet: vec![foot(0, 0.3, 0.02), foot(1, 0.5, 0.05)],
            actuators: vec![
                proto::Actuator {
                    stroke_m: 0.1,
                    ..Default::default()
                },
                proto::Actuator {
                    stroke_m: 0.08,
                    ..Default::default()
                },
            ],
            marker: Some(proto::Marker {
                body_index: 0,
                position_m: v(0.0, 0.0, 0.4),
                radius_m: 0.03,
            }),
            ..Default::default()
        };
        let reach = reach_from_marker_m(&robot).expect("a reach");
        // Two sections: one joint, the longest stroke.
        assert!(
            (reach - (4.25f64.sqrt() + 0.05 + 0.1)).abs() < 1e-12,
            "{reach}"
        );
        let without_marker = proto::RobotDescription {
            marker: None,
            ..robot
        };
        assert_eq!(reach_from_marker_m(&without_marker), None);
    }
}
