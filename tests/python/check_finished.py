"""Check that an MCAP record is finished as the official Python reader sees
it: a summary section with chunk and message indexes and statistics, and
the /evaluation messages it decodes with the embedded schemas, read through
the index. Prints what it found as JSON."""

import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(path: str) -> None:
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        found = {
            "summary": summary is not None,
            "chunk_indexes": len(summary.chunk_indexes) if summary else 0,
            "message_indexes": sum(len(c.message_index_offsets) for c in summary.chunk_indexes)
            if summary
            else 0,
            "statistics_messages": summary.statistics.message_count
            if summary and summary.statistics
            else 0,
        }
        ids = [
            decoded.id
            for _schema, _channel, _message, decoded in reader.iter_decoded_messages(
                topics=["/evaluation"]
            )
        ]
        found["evaluations"] = len(ids)
        found["evaluation_ids_in_order"] = ids == sorted(ids) and len(set(ids)) == len(ids)
    print(json.dumps(found))


if __name__ == "__main__":
    main(sys.argv[1])
