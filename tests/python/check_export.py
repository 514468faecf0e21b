"""Check `analyze export`'s Parquet tables against the record they came
from, with third-party readers only: pyarrow for the tables, the official
`mcap` reader with `mcap-protobuf-support` for the record.

Usage: check_export.py RECORD.mcap TABLES_DIR

Prints what it compared as JSON; exits non-zero with the difference when
something disagrees."""

import json
import sys

import pyarrow as pa
import pyarrow.parquet as pq
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def main(record: str, tables: str) -> None:
    genomes, evaluations, sensors = [], [], 0
    with open(record, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        topics = ["/genome", "/evaluation", "/sensors"]
        for _, channel, _, message in reader.iter_decoded_messages(topics=topics):
            if channel.topic == "/genome":
                genomes.append(message)
            elif channel.topic == "/evaluation":
                evaluations.append(message)
            else:
                sensors += 1

    table = pq.read_table(f"{tables}/genomes.parquet")
    schema = table.schema

    def list_of(name, is_value):
        kind = schema.field(name).type
        assert pa.types.is_list(kind) or pa.types.is_large_list(kind), (name, kind)
        assert is_value(kind.value_type), (name, kind)

    def is_text(kind):
        return pa.types.is_string(kind) or pa.types.is_large_string(kind) or pa.types.is_string_view(kind)

    list_of("parent_ids", pa.types.is_uint64)
    list_of("operations", is_text)
    for row in ("init", "switch_a", "switch_b"):
        list_of(row, pa.types.is_uint32)
    rows = table.to_pylist()
    assert len(rows) == len(genomes), (len(rows), len(genomes))
    for row, genome in zip(rows, genomes):
        assert row["genome_id"] == genome.id, (row, genome)
        assert row["cycle_period"] == genome.cycle_period, (row, genome)
        assert row["parent_ids"] == list(genome.parent_ids), (row, genome)
        assert row["operations"] == list(genome.operations), (row, genome)
        assert row["init"] == list(genome.init), (row, genome)
        assert row["switch_a"] == list(genome.switch_a), (row, genome)
        assert row["switch_b"] == list(genome.switch_b), (row, genome)

    rows = pq.read_table(f"{tables}/evaluations.parquet").to_pylist()
    assert len(rows) == len(evaluations)
    for row, evaluation in zip(rows, evaluations):
        assert row["evaluation_id"] == evaluation.id
        assert row["fitness"] == evaluation.fitness
        assert row["fitness_kind"] == "FITNESS_KIND_COM_DISPLACEMENT_M", row
    samples = pq.read_table(f"{tables}/sensor_samples.parquet").num_rows
    assert samples == sensors, (samples, sensors)
    print(
        json.dumps(
            {
                "genomes": len(genomes),
                "with_parents": sum(1 for g in genomes if len(g.parent_ids) > 0),
                "evaluations": len(evaluations),
                "sensor_samples": samples,
            }
        )
    )


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
