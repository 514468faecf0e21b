"""Make the record reader's seed corpus from a real record: its /run and
/robot, its first evaluation's genome, its first 12 steps (valves and
sensors), its /evaluation, and a generation and checkpoint, written by the
official Python writer three ways (zstd chunks, lz4 chunks, no chunks).
Most of each file is the schemas every record embeds; smaller copies
without them (our reader needs only their names) fuzz faster.

    make_seeds.py RECORD.mcap OUT_DIR
"""

import sys
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

KEEP_STEPS = 12


def messages(path: str):
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        kept = []
        steps = 0
        wanted = {"/generation": 1, "/checkpoint": 1}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            topic = channel.topic
            if topic in ("/run", "/robot"):
                kept.append((schema, channel, message))
            elif topic == "/genome" and not any(c.topic == "/genome" for _, c, _ in kept):
                kept.append((schema, channel, message))
            elif topic in ("/valves", "/sensors") and steps < KEEP_STEPS:
                kept.append((schema, channel, message))
                if topic == "/sensors":
                    steps += 1
            elif topic == "/evaluation" and not any(c.topic == "/evaluation" for _, c, _ in kept):
                kept.append((schema, channel, message))
            elif wanted.get(topic, 0) > 0:
                wanted[topic] -= 1
                kept.append((schema, channel, message))
        return metadata, kept


def write(path: Path, metadata, kept, schema_data: bool = True, **options) -> None:
    with open(path, "wb") as out:
        writer = Writer(out, **options)
        writer.start(profile="", library="nonaped make_seeds.py")
        for name, values in metadata:
            writer.add_metadata(name, values)
        schemas, channels = {}, {}
        for schema, channel, message in kept:
            if schema.id not in schemas:
                data = schema.data if schema_data else b""
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schemas[schema.id]
                )
            writer.add_message(
                channels[channel.id], message.log_time, message.data, message.publish_time
            )
        writer.finish()


def main(record: str, out_dir: str) -> None:
    metadata, kept = messages(record)
    out = Path(out_dir)
    write(out / "tiny-zstd.mcap", metadata, kept, compression=CompressionType.ZSTD, chunk_size=4096)
    write(out / "tiny-lz4.mcap", metadata, kept, compression=CompressionType.LZ4, chunk_size=4096)
    for name, options in [
        ("zstd", {"compression": CompressionType.ZSTD, "chunk_size": 2048}),
        ("lz4", {"compression": CompressionType.LZ4, "chunk_size": 2048}),
        ("none", {"compression": CompressionType.NONE, "chunk_size": 2048}),
    ]:
        write(out / f"bare-{name}.mcap", metadata, kept, schema_data=False, **options)
    write(
        out / "tiny-unchunked.mcap",
        metadata,
        kept,
        use_chunking=False,
        index_types=IndexType.NONE,
        use_statistics=False,
        use_summary_offsets=False,
        repeat_channels=False,
        repeat_schemas=False,
    )


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
