"""Decode every message of every channel of an MCAP record with the official
Python reader, using only the schemas embedded in the file. Prints, as JSON,
the message count per topic, the schema per topic, and a few decoded fields
for the caller to check against what it wrote."""

import io
import json
import sys

from PIL import Image

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory


def main(path: str) -> None:
    counts: dict[str, int] = {}
    schemas: dict[str, str] = {}
    fitness: list[float] = []
    foot_contacts: list[int] = []
    extensions: list[int] = []
    transforms: list[int] = []
    valves: list[int] = []
    urdf_links = 0
    points: list[int] = []
    image_formats: set[str] = set()
    image_sizes: set[tuple[int, int]] = set()
    image_bytes = 0
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory(), Ros2DecoderFactory()])
        for schema, channel, _message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            schemas[channel.topic] = schema.name
            if channel.topic == "/evaluation":
                fitness.append(decoded.fitness)
            elif channel.topic == "/sensors":
                foot_contacts.append(len(decoded.foot_contact))
                extensions.append(len(decoded.actuator_extension_m))
            elif channel.topic == "/tf":
                transforms.append(len(decoded.transforms))
            elif channel.topic == "/valves":
                valves.append(decoded.valves)
            elif channel.topic == "/robot_description":
                urdf_links = decoded.data.count("<link ")
            elif channel.topic == "/robot/points":
                points.append(len(decoded.data) // decoded.point_stride)
            elif channel.topic == "/camera/image":
                # Decoded by Pillow, not by the format the message claims.
                picture = Image.open(io.BytesIO(decoded.data))
                picture.load()
                image_formats.add(f"{decoded.format}:{picture.format}")
                image_sizes.add(picture.size)
                image_bytes += len(decoded.data)
        summary = reader.get_summary()
    print(
        json.dumps(
            {
                "counts": counts,
                "schemas": schemas,
                "fitness": fitness,
                "foot_contact_lengths": sorted(set(foot_contacts)),
                "extension_lengths": sorted(set(extensions)),
                "transform_lengths": sorted(set(transforms)),
                "valves_first": valves[:210],
                "urdf_links": urdf_links,
                "point_counts": sorted(set(points)),
                "image_formats": sorted(image_formats),
                "image_sizes": sorted(image_sizes),
                "image_bytes": image_bytes,
                "chunk_count": len(summary.chunk_indexes) if summary else 0,
            }
        )
    )


if __name__ == "__main__":
    main(sys.argv[1])
