//! The robot as built, as a URDF: one link per body with its primitive
//! shapes, each joined to `world` by a floating joint, so that `/tf`
//! (parent `world`, child = link name) places every link. This is what
//! `rerun run.mcap` and Foxglove draw from `/robot_description`, and what
//! `analyze urdf` writes out for ROS, Foxglove or MuJoCo.

use std::fmt::Write;

use glam::DVec3;

use super::dvec3;
use crate::proto;

/// Colours of the bodies: sections grey, cylinders blue, piston rods silver.
fn material(kind: proto::BodyKind, name: &str) -> (&'static str, &'static str) {
    match kind {
        proto::BodyKind::Section => ("section", "0.55 0.55 0.6 1"),
        _ if name.ends_with("_cylinder") => ("cylinder", "0.2 0.4 0.8 1"),
        _ => ("rod", "0.8 0.8 0.85 1"),
    }
}

/// Roll, pitch, yaw turning the z axis onto unit vector `d`.
fn rpy_from_z(d: DVec3) -> [f64; 3] {
    // Rotation about y by pitch then about z by yaw: z -> (sin p cos y, sin p sin y, cos p).
    let pitch = d.z.clamp(-1.0, 1.0).acos();
    let yaw = d.y.atan2(d.x);
    [0.0, pitch, yaw]
}

/// The URDF of a robot description.
pub fn urdf(robot: &proto::RobotDescription) -> String {
    let mut out = String::new();
    let name = if robot.name.is_empty() {
        "nonaped"
    } else {
        &robot.name
    };
    let _ = writeln!(out, r#"<?xml version="1.0"?>"#);
    let _ = writeln!(out, r#"<robot name="{name}">"#);
    for (material_name, rgba) in [
        ("section", "0.55 0.55 0.6 1"),
        ("cylinder", "0.2 0.4 0.8 1"),
        ("rod", "0.8 0.8 0.85 1"),
        ("foot", "0.15 0.15 0.15 1"),
        ("marker", "0.9 0.1 0.1 1"),
    ] {
        let _ = writeln!(
            out,
            r#"  <material name="{material_name}"><color rgba="{rgba}"/></material>"#
        );
    }
    let _ = writeln!(out, r#"  <link name="world"/>"#);
    let marker = robot
        .marker
        .as_ref()
        .map(|m| (m.body_index as usize, dvec3(m.position_m.as_ref())));
    for (index, body) in robot.bodies.iter().enumerate() {
        let (material_name, _) = material(body.kind(), &body.name);
        let _ = writeln!(out, r#"  <link name="{}">"#, body.name);
        let _ = writeln!(
            out,
            r#"    <inertial><mass value="{}"/><inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>"#,
            body.mass_kg
        );
        for shape in &body.shapes {
            let (a, b) = (dvec3(shape.a_m.as_ref()), dvec3(shape.b_m.as_ref()));
            let r = shape.radius_m;
            let is_marker = marker.is_some_and(|(i, p)| i == index && p == a);
            let shape_material = if is_marker {
                "marker"
            } else if shape.kind() == proto::ShapeKind::Sphere
                && body.kind() == proto::BodyKind::Section
            {
                "foot"
            } else {
                material_name
            };
            match shape.kind() {
                proto::ShapeKind::Capsule => {
                    let length = a.distance(b);
                    if length <= 0.0 {
                        continue;
                    }
                    let [roll, pitch, yaw] = rpy_from_z((b - a) / length);
                    let mid = (a + b) / 2.0;
                    let _ = writeln!(
                        out,
                        r#"    <visual><origin xyz="{} {} {}" rpy="{roll} {pitch} {yaw}"/><geometry><cylinder radius="{r}" length="{length}"/></geometry><material name="{shape_material}"/></visual>"#,
                        mid.x, mid.y, mid.z
                    );
                }
                _ => {
                    let _ = writeln!(
                        out,
                        r#"    <visual><origin xyz="{} {} {}" rpy="0 0 0"/><geometry><sphere radius="{r}"/></geometry><material name="{shape_material}"/></visual>"#,
                        a.x, a.y, a.z
                    );
                }
            }
        }
        let _ = writeln!(out, "  </link>");
        let _ = writeln!(
            out,
            r#"  <joint name="world_to_{0}" type="floating"><parent link="world"/><child link="{0}"/></joint>"#,
            body.name
        );
    }
    let _ = writeln!(out, "</robot>");
    out
}

/// A ROS 2 `std_msgs/msg/String` in CDR (little endian), as Rerun and
/// Foxglove expect on `/robot_description`.
pub fn ros2_string_cdr(text: &str) -> Vec<u8> {
    let mut out = Vec::with_capacity(text.len() + 9);
    out.extend_from_slice(&[0x00, 0x01, 0x00, 0x00]);
    out.extend_from_slice(&(text.len() as u32 + 1).to_le_bytes());
    out.extend_from_slice(text.as_bytes());
    out.push(0);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cdr_string_has_header_length_and_terminator() {
        assert_eq!(
            ros2_string_cdr("ab"),
            vec![0, 1, 0, 0, 3, 0, 0, 0, b'a', b'b', 0]
        );
    }

    #[test]
    fn z_is_turned_onto_the_given_direction() {
        for d in [
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, -1.0],
            [0.6, 0.0, 0.8],
            [0.36, 0.48, 0.8],
        ] {
            let [_, p, y] = rpy_from_z(DVec3::from_array(d));
            let turned = [p.sin() * y.cos(), p.sin() * y.sin(), p.cos()];
            for i in 0..3 {
                assert!((turned[i] - d[i]).abs() < 1e-12, "{d:?} -> {turned:?}");
            }
        }
    }
}
