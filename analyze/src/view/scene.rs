//! The robot in 3D: the sections placed by their poses, feet coloured by
//! contact, the actuators as lines between their anchors coloured by their
//! valve pair, the marker and its trail, the centre of mass with its drop
//! to the ground, and the support polygon of the touching feet.

use std::collections::HashMap;

use glam::DVec3;
use nonaped_schemas::contract::{Pose, ValvePair};
use nonaped_schemas::{EvaluationRecord, StampedSample, proto};

use super::lanes::{AIR_COLOR, TOUCH_COLOR, UNSUPPORTED_COLOR, pair_color};
use super::{Painter, Result, f32x3, rerun};
use crate::stability;

const MARKER_COLOR: u32 = 0xE0_1B_24_FF;
const COM_COLOR: u32 = 0x6A_3D_9A_FF;
const SUPPORTED_COLOR: u32 = 0x2C_A0_2C_FF;
/// The camera's marker over a replay: yellow, as on its images.
const CAMERA_MARKER_COLOR: u32 = 0xFF_FF_00_FF;

fn dvec3(v: Option<&proto::Vector3>) -> DVec3 {
    v.map_or(DVec3::ZERO, |&v| v.into())
}

/// What does not change: the coordinate system, the sections' shapes, the
/// feet and the marker in their sections, the lines' styles.
pub(super) fn statics(painter: &Painter) -> Result<()> {
    let rec = &painter.rec;
    rec.log_static("/", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())?;
    let robot = &painter.robot;
    for &index in painter.geometry.sections() {
        let body = &robot.bodies[index];
        let base = format!("robot/{}", body.name);
        let capsules: Vec<&proto::Shape> = body
            .shapes
            .iter()
            .filter(|s| s.kind() == proto::ShapeKind::Capsule)
            .collect();
        rec.log_static(
            format!("{base}/frame"),
            &rerun::LineStrips3D::new(
                capsules
                    .iter()
                    .map(|s| [f32x3(dvec3(s.a_m.as_ref())), f32x3(dvec3(s.b_m.as_ref()))]),
            )
            .with_radii(capsules.iter().map(|s| s.radius_m as f32))
            .with_colors([0x5A_5A_5A_FFu32]),
        )?;
        let feet: Vec<&proto::Foot> = robot
            .feet
            .iter()
            .filter(|f| f.body_index as usize == index)
            .collect();
        if !feet.is_empty() {
            rec.log_static(
                format!("{base}/feet"),
                &rerun::Points3D::new(feet.iter().map(|f| f32x3(dvec3(f.position_m.as_ref()))))
                    .with_radii(feet.iter().map(|f| f.radius_m as f32 * 1.3))
                    .with_labels(feet.iter().map(|f| f.name.clone())),
            )?;
        }
        if let Some(marker) = robot
            .marker
            .as_ref()
            .filter(|m| m.body_index as usize == index)
        {
            rec.log_static(
                format!("{base}/marker"),
                &rerun::Points3D::new([f32x3(dvec3(marker.position_m.as_ref()))])
                    .with_radii([marker.radius_m as f32])
                    .with_colors([MARKER_COLOR]),
            )?;
        }
    }
    rec.log_static(
        "robot/actuators",
        &rerun::LineStrips3D::update_fields().with_radii([0.008f32]),
    )?;
    rec.log_static(
        "robot/marker_trail",
        &rerun::LineStrips3D::update_fields()
            .with_radii([0.004f32])
            .with_colors([MARKER_COLOR]),
    )?;
    Ok(())
}

/// The centre of mass and its ground projection.
fn com_over_ground(s: &StampedSample) -> [[f32; 3]; 2] {
    let com = f32x3(s.sample.center_of_mass_m);
    [com, [com[0], com[1], 0.0]]
}

/// One evaluation's 3D scene.
pub(super) fn trial(painter: &Painter, id: u64, record: &EvaluationRecord) -> Result<()> {
    let rec = &painter.rec;
    let samples = &record.samples;
    let n = samples.len();
    let times: Vec<u64> = samples.iter().map(|s| s.log_time_ns).collect();
    rec.send_columns(
        "robot/center_of_mass",
        painter.timelines(&times, id),
        rerun::Points3D::update_fields()
            .with_positions(samples.iter().flat_map(com_over_ground))
            .with_radii(std::iter::repeat_n([0.03f32, 0.015], n).flatten())
            .with_colors(std::iter::repeat_n([COM_COLOR, COM_COLOR], n).flatten())
            .columns(std::iter::repeat_n(2, n))?,
    )?;
    rec.send_columns(
        "robot/center_of_mass/drop",
        painter.timelines(&times, id),
        rerun::LineStrips3D::update_fields()
            .with_strips(samples.iter().map(|s| com_over_ground(s).to_vec()))
            .with_radii(std::iter::repeat_n(0.002f32, n))
            .with_colors(std::iter::repeat_n(COM_COLOR, n))
            .columns_of_unit_batches()?,
    )?;
    // The trail: the marker's path so far in this evaluation, every third
    // step and the current one.
    rec.send_columns(
        "robot/marker_trail",
        painter.timelines(&times, id),
        rerun::LineStrips3D::update_fields()
            .with_strips((0..n).map(|i| {
                let mut strip: Vec<[f32; 3]> = (0..i)
                    .step_by(3)
                    .map(|j| f32x3(samples[j].sample.marker_m))
                    .collect();
                strip.push(f32x3(samples[i].sample.marker_m));
                strip
            }))
            .columns_of_unit_batches()?,
    )?;
    bodies(painter, id, record)
}

/// Section poses, foot colours, actuator lines and the support polygon:
/// everything placed by `/tf` (absent on hardware, which has no poses).
fn bodies(painter: &Painter, id: u64, record: &EvaluationRecord) -> Result<()> {
    let posed: Vec<&StampedSample> = record
        .samples
        .iter()
        .filter(|s| !s.sample.body_poses.is_empty())
        .collect();
    if posed.is_empty() {
        return Ok(());
    }
    let times: Vec<u64> = posed.iter().map(|s| s.log_time_ns).collect();
    sections(painter, id, &posed, &times)?;
    actuators(painter, id, record, &posed, &times)?;
    support(painter, id, &posed, &times)
}

/// Each section's pose and its feet's colours (touching or not).
fn sections(painter: &Painter, id: u64, posed: &[&StampedSample], times: &[u64]) -> Result<()> {
    let rec = &painter.rec;
    let geometry = &painter.geometry;
    for &section in geometry.sections() {
        // The stream reads the sections' poses with every part's.
        let poses: Vec<Pose> = posed
            .iter()
            .map(|s| s.sample.body_poses[section].unwrap_or(Pose::IDENTITY))
            .collect();
        let frame = &geometry.frames()[section];
        rec.send_columns(
            format!("robot/{frame}"),
            painter.timelines(times, id),
            rerun::Transform3D::update_fields()
                .with_many_translation(poses.iter().map(|p| f32x3(p.translation_m)))
                .with_many_quaternion(
                    poses
                        .iter()
                        .map(|p| rerun::Quaternion::from_xyzw(p.rotation.as_quat().to_array())),
                )
                .columns_of_unit_batches()?,
        )?;
        let feet: Vec<usize> = (0..painter.robot.feet.len())
            .filter(|&i| geometry.foot_body(i) == Some(section))
            .collect();
        if feet.is_empty() {
            continue;
        }
        rec.send_columns(
            format!("robot/{frame}/feet"),
            painter.timelines(times, id),
            rerun::Points3D::update_fields()
                .with_colors(posed.iter().flat_map(|s| {
                    feet.iter().map(|&i| {
                        if s.sample.foot_contact.get(i) == Some(&true) {
                            TOUCH_COLOR
                        } else {
                            AIR_COLOR
                        }
                    })
                }))
                .columns(std::iter::repeat_n(feet.len(), posed.len()))?,
        )?;
    }
    Ok(())
}

/// The actuators as lines between their anchors, coloured by the valve
/// pair in force during each step.
fn actuators(
    painter: &Painter,
    id: u64,
    record: &EvaluationRecord,
    posed: &[&StampedSample],
    times: &[u64],
) -> Result<()> {
    let count = painter.robot.actuators.len();
    let command: HashMap<u32, u32> = record
        .commands
        .iter()
        .map(|c| (c.command.step, c.command.valves))
        .collect();
    painter.rec.send_columns(
        "robot/actuators",
        painter.timelines(times, id),
        rerun::LineStrips3D::update_fields()
            .with_strips(posed.iter().flat_map(|s| {
                (0..count).map(|k| {
                    painter
                        .geometry
                        .actuator(&s.sample.body_poses, k)
                        .map(|ends| ends.map(f32x3).to_vec())
                        .unwrap_or_default()
                })
            }))
            .with_colors(posed.iter().flat_map(|s| {
                let bits = command.get(&s.sample.step).copied();
                (0..count)
                    .map(move |k| bits.map_or(AIR_COLOR, |bits| pair_color(ValvePair::of(bits, k))))
            }))
            .columns(std::iter::repeat_n(count, posed.len()))?,
    )?;
    Ok(())
}

/// The support polygon of the touching feet, the one the support rule of
/// the dynamic fraction uses: green when the centre of mass is over it.
fn support(painter: &Painter, id: u64, posed: &[&StampedSample], times: &[u64]) -> Result<()> {
    let polygons: Vec<(Vec<[f32; 3]>, u32)> = posed
        .iter()
        .map(|s| {
            let sample = &s.sample;
            let feet = painter
                .geometry
                .touching_feet_xy(&sample.body_poses, sample.contact_bits());
            let com = sample.center_of_mass_m.truncate();
            let outside = stability::com_outside_support(com, &feet);
            let mut hull: Vec<[f32; 3]> = stability::convex_hull(&feet)
                .iter()
                .map(|p| [p.x as f32, p.y as f32, 0.001])
                .collect();
            if hull.len() >= 3 {
                hull.push(hull[0]);
            }
            let color = if outside {
                UNSUPPORTED_COLOR
            } else {
                SUPPORTED_COLOR
            };
            (hull, color)
        })
        .collect();
    painter.rec.send_columns(
        "robot/support_polygon",
        painter.timelines(times, id),
        rerun::LineStrips3D::update_fields()
            .with_strips(polygons.iter().map(|(hull, _)| hull.clone()))
            .with_colors(polygons.iter().map(|&(_, color)| color))
            .with_radii(std::iter::repeat_n(0.005f32, posed.len()))
            .columns_of_unit_batches()?,
    )?;
    Ok(())
}

/// Over a replay drawn beside a robot's record: the markers the camera
/// found before and after the trial, moved so that the one before is
/// where the replay's marker starts (the camera's coordinates are the
/// cage's, and where the robot faced is not known: the distance between
/// the two is the camera's, their direction the cage's).
pub(super) fn camera_marker(
    painter: &Painter,
    id: u64,
    record: &EvaluationRecord,
    replay: &EvaluationRecord,
) -> Result<()> {
    let found: Vec<&proto::MarkerDetection> = record.markers.iter().filter(|m| m.found).collect();
    let (Some(before), Some(first)) = (
        found
            .iter()
            .find(|m| m.phase() == proto::CameraPhase::Before),
        replay.samples.first(),
    ) else {
        return Ok(());
    };
    let start = first.sample.marker_m;
    let at = |m: &proto::MarkerDetection| {
        [
            (start.x + m.x_m - before.x_m) as f32,
            (start.y + m.y_m - before.y_m) as f32,
            0.0,
        ]
    };
    // Each at the time of its image, the after one kept to the end.
    let shown: Vec<(u64, Vec<[f32; 3]>)> = found
        .iter()
        .scan(Vec::new(), |so_far: &mut Vec<[f32; 3]>, m| {
            so_far.push(at(m));
            Some((m.image_unix_ns.max(first.log_time_ns), so_far.clone()))
        })
        .collect();
    let times: Vec<u64> = shown.iter().map(|(t, _)| *t).collect();
    painter.rec.send_columns(
        "robot/camera_marker",
        painter.timelines(&times, id),
        rerun::Points3D::update_fields()
            .with_positions(shown.iter().flat_map(|(_, p)| p.clone()))
            .with_radii(
                shown
                    .iter()
                    .flat_map(|(_, p)| std::iter::repeat_n(0.025f32, p.len())),
            )
            .with_colors(
                shown
                    .iter()
                    .flat_map(|(_, p)| std::iter::repeat_n(CAMERA_MARKER_COLOR, p.len())),
            )
            .columns(shown.iter().map(|(_, p)| p.len()))?,
    )?;
    Ok(())
}
