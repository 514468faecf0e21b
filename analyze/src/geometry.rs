//! The robot as built (`/robot`) placed by its recorded poses (`/tf`):
//! feet, actuator anchors and the marker in world coordinates.
//!
//! A `/tf` message carries all 27 bodies; the analyses need only the
//! sections (feet and anchors are fixed in them). [`PoseReader`] walks the
//! protobuf wire format of `foxglove.FrameTransforms` and decodes just the
//! transforms whose child frame is one of the wanted bodies, skipping the
//! rest without allocating.

use nonaped_schemas::{proto, xyz as v3};

/// A `/tf` message that is not valid protobuf.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid foxglove.FrameTransforms: {0}")]
pub struct DecodeError(&'static str);

impl DecodeError {
    fn new(what: &'static str) -> Self {
        DecodeError(what)
    }
}

/// A base-128 varint, as protobuf writes it.
fn decode_varint(data: &mut &[u8]) -> Result<u64, DecodeError> {
    let mut value = 0u64;
    for (i, &byte) in data.iter().enumerate().take(10) {
        value |= u64::from(byte & 0x7F) << (7 * i);
        if byte & 0x80 == 0 {
            *data = &data[i + 1..];
            return Ok(value);
        }
    }
    Err(DecodeError::new("invalid varint"))
}

/// A rigid pose: a body-frame point `p` is at `translation + rotation(p)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub translation: [f64; 3],
    /// Unit quaternion (x, y, z, w).
    pub rotation: [f64; 4],
}

impl Pose {
    /// Where the body-frame point `p` is in the world.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = nonaped_schemas::rotate(self.rotation, p);
        std::array::from_fn(|i| self.translation[i] + r[i])
    }
}

/// Decodes the poses of chosen frames out of encoded `/tf` messages.
#[derive(Debug, Clone)]
pub struct PoseReader {
    frames: Vec<String>,
}

impl PoseReader {
    /// A reader for these child frame names; poses come back in this order.
    pub fn new(frames: impl IntoIterator<Item = String>) -> Self {
        PoseReader {
            frames: frames.into_iter().collect(),
        }
    }

    /// The frame names, in the order of [`PoseReader::read`]'s output.
    pub fn frames(&self) -> &[String] {
        &self.frames
    }

    /// Fills `out[i]` with the pose of frame `i` from one encoded
    /// `foxglove.FrameTransforms`, `None` where the message lacks it.
    pub fn read(&self, mut data: &[u8], out: &mut [Option<Pose>]) -> Result<(), DecodeError> {
        out.iter_mut().for_each(|pose| *pose = None);
        while !data.is_empty() {
            let (field, wire) = key(&mut data)?;
            if field == 1 && wire == WIRE_LEN {
                let transform = length_delimited(&mut data)?;
                self.read_transform(transform, out)?;
            } else {
                skip(wire, &mut data)?;
            }
        }
        Ok(())
    }

    fn read_transform(&self, mut data: &[u8], out: &mut [Option<Pose>]) -> Result<(), DecodeError> {
        let mut name: Option<&[u8]> = None;
        let mut translation: &[u8] = &[];
        let mut rotation: &[u8] = &[];
        while !data.is_empty() {
            let (field, wire) = key(&mut data)?;
            match (field, wire) {
                (3, WIRE_LEN) => name = Some(length_delimited(&mut data)?),
                (4, WIRE_LEN) => translation = length_delimited(&mut data)?,
                (5, WIRE_LEN) => rotation = length_delimited(&mut data)?,
                _ => skip(wire, &mut data)?,
            }
        }
        let name = name.unwrap_or_default();
        let Some(slot) = self.frames.iter().position(|f| f.as_bytes() == name) else {
            return Ok(());
        };
        let mut t = [0.0; 3];
        doubles(translation, &mut t)?;
        let mut q = [0.0; 4];
        doubles(rotation, &mut q)?;
        out[slot] = Some(Pose {
            translation: t,
            rotation: q,
        });
        Ok(())
    }
}

const WIRE_VARINT: u64 = 0;
const WIRE_FIXED64: u64 = 1;
const WIRE_LEN: u64 = 2;
const WIRE_FIXED32: u64 = 5;

fn key(data: &mut &[u8]) -> Result<(u64, u64), DecodeError> {
    let key = decode_varint(data)?;
    Ok((key >> 3, key & 7))
}

fn length_delimited<'a>(data: &mut &'a [u8]) -> Result<&'a [u8], DecodeError> {
    let len = decode_varint(data)?;
    let len = usize::try_from(len).map_err(|_| DecodeError::new("length out of range"))?;
    if len > data.len() {
        return Err(DecodeError::new("buffer underflow"));
    }
    let (head, tail) = data.split_at(len);
    *data = tail;
    Ok(head)
}

fn skip(wire: u64, data: &mut &[u8]) -> Result<(), DecodeError> {
    let n = match wire {
        WIRE_VARINT => {
            decode_varint(data)?;
            return Ok(());
        }
        WIRE_LEN => {
            length_delimited(data)?;
            return Ok(());
        }
        WIRE_FIXED64 => 8,
        WIRE_FIXED32 => 4,
        _ => return Err(DecodeError::new("unsupported wire type")),
    };
    if n > data.len() {
        return Err(DecodeError::new("buffer underflow"));
    }
    *data = &data[n..];
    Ok(())
}

/// Fields 1..=N of a message of doubles (`Vector3`, `Quaternion`); absent
/// fields stay zero, as proto3 says.
fn doubles<const N: usize>(mut data: &[u8], out: &mut [f64; N]) -> Result<(), DecodeError> {
    while !data.is_empty() {
        let (field, wire) = key(&mut data)?;
        let index = field as usize;
        if wire == WIRE_FIXED64 && (1..=N).contains(&index) && data.len() >= 8 {
            let (bytes, rest) = data.split_at(8);
            let mut raw = [0u8; 8];
            raw.copy_from_slice(bytes);
            out[index - 1] = f64::from_le_bytes(raw);
            data = rest;
        } else {
            skip(wire, &mut data)?;
        }
    }
    Ok(())
}

/// A point fixed in a body: (index into the read poses, position in it).
type Fixed = (usize, [f64; 3]);

/// The parts of the robot the analyses place in the world, each fixed in
/// one body, with the bodies' poses read from `/tf`.
#[derive(Debug, Clone)]
pub struct RobotGeometry {
    reader: PoseReader,
    /// Per foot: where it is fixed.
    feet: Vec<Option<Fixed>>,
    /// Per actuator: both anchors.
    actuators: Vec<Option<[Fixed; 2]>>,
    marker: Option<Fixed>,
}

impl RobotGeometry {
    /// The feet, anchors and marker of `robot`, to be placed by the poses of
    /// the bodies they belong to.
    pub fn new(robot: &proto::RobotDescription) -> Self {
        let mut bodies: Vec<u32> = Vec::new();
        let mut slot = |body: u32| -> Option<usize> {
            robot.bodies.get(body as usize)?;
            Some(match bodies.iter().position(|&b| b == body) {
                Some(i) => i,
                None => {
                    bodies.push(body);
                    bodies.len() - 1
                }
            })
        };
        let feet = robot
            .feet
            .iter()
            .map(|f| Some((slot(f.body_index)?, v3(f.position_m.as_ref()))))
            .collect();
        let actuators = robot
            .actuators
            .iter()
            .map(|a| {
                Some([
                    (slot(a.section_a)?, v3(a.anchor_a_m.as_ref())),
                    (slot(a.section_b)?, v3(a.anchor_b_m.as_ref())),
                ])
            })
            .collect();
        let marker = robot
            .marker
            .as_ref()
            .and_then(|m| Some((slot(m.body_index)?, v3(m.position_m.as_ref()))));
        let reader = PoseReader::new(
            bodies
                .iter()
                .map(|&b| robot.bodies[b as usize].name.clone()),
        );
        RobotGeometry {
            reader,
            feet,
            actuators,
            marker,
        }
    }

    /// The reader of the poses this geometry needs.
    pub fn pose_reader(&self) -> &PoseReader {
        &self.reader
    }

    /// A buffer for [`PoseReader::read`].
    pub fn pose_buffer(&self) -> Vec<Option<Pose>> {
        vec![None; self.reader.frames().len()]
    }

    /// Foot `i` in the world (order of `/robot`'s feet).
    pub fn foot(&self, poses: &[Option<Pose>], i: usize) -> Option<[f64; 3]> {
        let (slot, p) = (*self.feet.get(i)?)?;
        Some(poses.get(slot).copied().flatten()?.apply(p))
    }

    /// Both anchors of actuator `k` in the world.
    pub fn actuator(&self, poses: &[Option<Pose>], k: usize) -> Option<[[f64; 3]; 2]> {
        let ends = (*self.actuators.get(k)?)?;
        let place = |(slot, p): Fixed| poses.get(slot).copied().flatten().map(|pose| pose.apply(p));
        Some([place(ends[0])?, place(ends[1])?])
    }

    /// The marker in the world.
    pub fn marker(&self, poses: &[Option<Pose>]) -> Option<[f64; 3]> {
        let (slot, p) = self.marker?;
        Some(poses.get(slot).copied().flatten()?.apply(p))
    }

    /// Ground positions (x, y) of the feet whose bit is set in `bits`.
    pub fn touching_feet_xy(&self, poses: &[Option<Pose>], bits: u16) -> Vec<[f64; 2]> {
        (0..self.feet.len())
            .filter(|i| bits >> i & 1 == 1)
            .filter_map(|i| self.foot(poses, i))
            .map(|p| [p[0], p[1]])
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nonaped_schemas::foxglove_messages as fox;
    use prost::Message;

    fn transform(name: &str, t: [f64; 3], q: [f64; 4]) -> fox::FrameTransform {
        fox::FrameTransform {
            timestamp: Some(fox::Timestamp::new(3, 25_000_000)),
            parent_frame_id: "world".into(),
            child_frame_id: name.into(),
            translation: Some(fox::Vector3 {
                x: t[0],
                y: t[1],
                z: t[2],
            }),
            rotation: Some(fox::Quaternion {
                x: q[0],
                y: q[1],
                z: q[2],
                w: q[3],
            }),
        }
    }

    /// The wire walk agrees with prost's full decode, including frames
    /// absent from the message and zero fields proto3 leaves out.
    #[test]
    fn reads_the_chosen_frames_like_prost() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let message = fox::FrameTransforms {
            transforms: vec![
                transform("front", [0.342, 0.0, 0.21], [0.0, 0.0, 0.0, 1.0]),
                transform("center", [-0.001, 0.25, 0.0], [0.0, 0.0, h, h]),
                transform("actuator1_rod", [9.0, 9.0, 9.0], [1.0, 0.0, 0.0, 0.0]),
                transform(
                    "back",
                    [-0.342, -1e-9, 0.2],
                    [0.1, -0.2, 0.3, 0.927_361_849_549_570_4],
                ),
            ],
        };
        let bytes = message.encode_to_vec();
        let decoded = fox::FrameTransforms::decode(bytes.as_slice()).unwrap();
        let reader = PoseReader::new(["back", "front", "nowhere", "center"].map(String::from));
        let mut out = vec![None; 4];
        reader.read(&bytes, &mut out).unwrap();
        let expect = |name: &str| {
            let t = decoded
                .transforms
                .iter()
                .find(|t| t.child_frame_id == name)
                .unwrap();
            let (p, q) = (t.translation.unwrap(), t.rotation.unwrap());
            Some(Pose {
                translation: [p.x, p.y, p.z],
                rotation: [q.x, q.y, q.z, q.w],
            })
        };
        assert_eq!(
            out,
            vec![expect("back"), expect("front"), None, expect("center")]
        );
    }

    #[test]
    fn rejects_a_cut_message() {
        let bytes = fox::FrameTransforms {
            transforms: vec![transform("front", [1.0, 2.0, 3.0], [0.0, 0.0, 0.0, 1.0])],
        }
        .encode_to_vec();
        let reader = PoseReader::new(["front".to_owned()]);
        let mut out = vec![None];
        assert!(reader.read(&bytes[..bytes.len() - 3], &mut out).is_err());
    }

    #[test]
    fn varints_decode_as_protobuf_writes_them() {
        for value in [0u64, 1, 127, 128, 300, 1 << 35, u64::MAX] {
            let mut bytes = Vec::new();
            prost::encoding::encode_varint(value, &mut bytes);
            bytes.push(0xAB);
            let mut data = bytes.as_slice();
            assert_eq!(decode_varint(&mut data), Ok(value));
            assert_eq!(data, &[0xAB]);
        }
        assert!(decode_varint(&mut &[0x80u8, 0x80][..]).is_err());
    }

    #[test]
    fn a_pose_turns_then_moves() {
        let h = std::f64::consts::FRAC_1_SQRT_2;
        // 90° about z, then +1 m in x: (1, 0, 0) -> (1, 1, 0).
        let pose = Pose {
            translation: [1.0, 0.0, 0.0],
            rotation: [0.0, 0.0, h, h],
        };
        let p = pose.apply([1.0, 0.0, 0.0]);
        assert!((p[0] - 1.0).abs() < 1e-12 && (p[1] - 1.0).abs() < 1e-12 && p[2].abs() < 1e-12);
    }
}
