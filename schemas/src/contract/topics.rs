//! Topic names and message types of the record (docs/record.md, "Topics").
//!
//! Users' notebooks and other tools read records by these names: never rename.

use std::borrow::Cow;

/// A topic of the record, with the message type published on it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    /// `nonaped.v1.Run`, once, first.
    Run,
    /// `nonaped.v1.RobotDescription`, once, at the start.
    Robot,
    /// `nonaped.v1.Genome`, once per evaluation, before its steps.
    Genome,
    /// `nonaped.v1.ValveCommand`, once per control step.
    Valves,
    /// `nonaped.v1.SensorSample`, once per control step.
    Sensors,
    /// `foxglove.FrameTransforms` of all 27 bodies, once per control step.
    Tf,
    /// `nonaped.v1.Evaluation`, once per evaluation, after its steps.
    Evaluation,
    /// `nonaped.v1.Generation`, once per generation.
    Generation,
    /// `nonaped.v1.Checkpoint`, once per generation.
    Checkpoint,
    /// The robot as built as a URDF (`std_msgs/msg/String`, CDR), once, for
    /// raw playback in Rerun and Foxglove.
    RobotDescription,
    /// `foxglove.PointCloud` of the feet, the marker and the centre of mass,
    /// once per control step.
    RobotPoints,
    /// Hardware: `foxglove.CompressedImage`, the overhead camera before and
    /// after each trial.
    CameraImage,
    /// Hardware: `nonaped.v1.MarkerDetection`, the marker found in each image.
    CameraMarker,
    /// Hardware: `nonaped.v1.FailedAttempt`, a trial that gave no fitness.
    Attempt,
    /// A model-assisted run: `nonaped.v1.ModelStep`, before each trial.
    Model,
}

impl Topic {
    /// Every topic, in the order channels are registered.
    pub const ALL: [Topic; 15] = [
        Topic::Run,
        Topic::Robot,
        Topic::Genome,
        Topic::Valves,
        Topic::Sensors,
        Topic::Tf,
        Topic::Evaluation,
        Topic::Generation,
        Topic::Checkpoint,
        Topic::RobotDescription,
        Topic::RobotPoints,
        Topic::CameraImage,
        Topic::CameraMarker,
        Topic::Attempt,
        Topic::Model,
    ];

    /// Only hardware records have it; its channel is registered when first
    /// written, so a simulated record has none.
    pub fn hardware_only(self) -> bool {
        matches!(
            self,
            Topic::CameraImage | Topic::CameraMarker | Topic::Attempt | Topic::Model
        )
    }

    /// The topic name on the record.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Run => "/run",
            Topic::Robot => "/robot",
            Topic::Genome => "/genome",
            Topic::Valves => "/valves",
            Topic::Sensors => "/sensors",
            Topic::Tf => "/tf",
            Topic::Evaluation => "/evaluation",
            Topic::Generation => "/generation",
            Topic::Checkpoint => "/checkpoint",
            Topic::RobotDescription => "/robot_description",
            Topic::RobotPoints => "/robot/points",
            Topic::CameraImage => "/camera/image",
            Topic::CameraMarker => "/camera/marker",
            Topic::Attempt => "/attempt",
            Topic::Model => "/model",
        }
    }

    /// Fully qualified protobuf message name, the MCAP schema name.
    pub fn schema_name(self) -> &'static str {
        match self {
            Topic::Run => "nonaped.v1.Run",
            Topic::Robot => "nonaped.v1.RobotDescription",
            Topic::Genome => "nonaped.v1.Genome",
            Topic::Valves => "nonaped.v1.ValveCommand",
            Topic::Sensors => "nonaped.v1.SensorSample",
            Topic::Tf => "foxglove.FrameTransforms",
            Topic::Evaluation => "nonaped.v1.Evaluation",
            Topic::Generation => "nonaped.v1.Generation",
            Topic::Checkpoint => "nonaped.v1.Checkpoint",
            Topic::RobotDescription => "std_msgs/msg/String",
            Topic::RobotPoints => "foxglove.PointCloud",
            Topic::CameraImage => "foxglove.CompressedImage",
            Topic::CameraMarker => "nonaped.v1.MarkerDetection",
            Topic::Attempt => "nonaped.v1.FailedAttempt",
            Topic::Model => "nonaped.v1.ModelStep",
        }
    }

    /// The topic of a record by name.
    pub fn from_name(name: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|topic| topic.name() == name)
    }

    /// The MCAP schema encoding: `protobuf`, or `ros2msg` for the URDF.
    pub fn schema_encoding(self) -> &'static str {
        match self {
            Topic::RobotDescription => "ros2msg",
            _ => "protobuf",
        }
    }

    /// The MCAP message encoding: `protobuf`, or `cdr` for the URDF.
    pub fn message_encoding(self) -> &'static str {
        match self {
            Topic::RobotDescription => "cdr",
            _ => "protobuf",
        }
    }

    /// The schema data: a FileDescriptorSet, or the ROS 2 message definition.
    pub fn schema_data(self) -> Cow<'static, [u8]> {
        use foxglove::Encode;
        let foxglove_schema = |schema: Option<foxglove::Schema>| {
            schema
                .map(|schema| schema.data)
                .unwrap_or(Cow::Borrowed(&[]))
        };
        match self {
            Topic::Tf => foxglove_schema(foxglove::messages::FrameTransforms::get_schema()),
            Topic::RobotPoints => foxglove_schema(foxglove::messages::PointCloud::get_schema()),
            Topic::CameraImage => {
                foxglove_schema(foxglove::messages::CompressedImage::get_schema())
            }
            Topic::RobotDescription => Cow::Borrowed(b"string data"),
            _ => Cow::Borrowed(crate::FILE_DESCRIPTOR_SET),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[test]
    fn every_schema_name_is_defined_in_its_embedded_descriptor_set() {
        for topic in Topic::ALL
            .into_iter()
            .filter(|t| t.schema_encoding() == "protobuf")
        {
            let fds = prost_types::FileDescriptorSet::decode(topic.schema_data().as_ref())
                .expect("schema data is a FileDescriptorSet");
            let (package, message) = topic
                .schema_name()
                .rsplit_once('.')
                .expect("qualified name");
            let found = fds.file.iter().any(|file| {
                file.package() == package && file.message_type.iter().any(|m| m.name() == message)
            });
            assert!(found, "{} missing from its schema", topic.schema_name());
        }
    }

    #[test]
    fn names_round_trip() {
        for topic in Topic::ALL {
            assert_eq!(Topic::from_name(topic.name()), Some(topic));
        }
        assert_eq!(Topic::from_name("/nope"), None);
    }
}
