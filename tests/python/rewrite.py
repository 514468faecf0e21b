"""Rewrite an MCAP record with the official Python `mcap` writer, keeping
every schema, channel, message and metadata record as it is: what another
tool writing our schemas produces.

    rewrite.py IN OUT unchunked   no chunks, no summary, no indexes
    rewrite.py IN OUT lz4         lz4-compressed chunks, fully indexed
"""

import sys

from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer


def main(source: str, target: str, style: str) -> None:
    with open(source, "rb") as inp, open(target, "wb") as out:
        reader = make_reader(inp)
        if style == "unchunked":
            writer = Writer(
                out,
                use_chunking=False,
                index_types=IndexType.NONE,
                repeat_channels=False,
                repeat_schemas=False,
                use_statistics=False,
                use_summary_offsets=False,
            )
        elif style == "lz4":
            writer = Writer(out, compression=CompressionType.LZ4, chunk_size=1 << 20)
        else:
            raise SystemExit(f"unknown style {style}")
        writer.start(profile="", library="python mcap rewrite.py")
        for metadata in reader.iter_metadata():
            writer.add_metadata(metadata.name, dict(metadata.metadata))
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(
                    channel.topic,
                    channel.message_encoding,
                    schemas.get(channel.schema_id, 0),
                    dict(channel.metadata),
                )
            writer.add_message(
                channels[channel.id],
                message.log_time,
                message.data,
                message.publish_time,
                message.sequence,
            )
        writer.finish()


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3])
