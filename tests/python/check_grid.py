"""Check, with the official Python MCAP reader, that a record kept its poses on
a grid: every /tf value of GRID.mcap is the matching value of EXACT.mcap (the
same run with pose_grid_bits = 0) rounded to the nearest multiple of 2^-BITS m
(translations) or 2^-(BITS + 2) (quaternion components), ties away from zero,
bit for bit; every /robot/points coordinate is on the grid and within half a
step (and an f32 rounding) of the exact record's. Both records' /run must say
their grid.

Usage: check_grid.py EXACT.mcap GRID.mcap BITS. Prints a JSON report; exits 1
naming the first value that is off."""

import json
import sys

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def read(path: str):
    """/run's pose_grid_bits, the /tf values (messages × bodies × 7) and the
    /robot/points coordinates (messages × points × 3)."""
    bits = None
    tf, points = [], []
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, decoded in reader.iter_decoded_messages(
            topics=["/run", "/tf", "/robot/points"]
        ):
            if channel.topic == "/run":
                bits = decoded.pose_grid_bits
            elif channel.topic == "/tf":
                tf.append(
                    [
                        [
                            t.translation.x,
                            t.translation.y,
                            t.translation.z,
                            t.rotation.x,
                            t.rotation.y,
                            t.rotation.z,
                            t.rotation.w,
                        ]
                        for t in decoded.transforms
                    ]
                )
            else:
                cloud = np.frombuffer(decoded.data, dtype=np.uint8).reshape(-1, decoded.point_stride)
                points.append(cloud[:, :12].copy().view("<f4").astype(np.float64))
    return bits, np.array(tf), np.array(points)


def on_grid(values: np.ndarray, step: float) -> np.ndarray:
    """Round half away from zero to multiples of step (a power of two, so the
    scaling is exact)."""
    return np.copysign(np.floor(np.abs(values) / step + 0.5), values) * step


def fail(what: str) -> None:
    print(what, file=sys.stderr)
    sys.exit(1)


def main(exact_path: str, grid_path: str, bits: int) -> None:
    exact_bits, exact_tf, exact_points = read(exact_path)
    grid_bits, grid_tf, grid_points = read(grid_path)
    if exact_bits != 0 or grid_bits != bits:
        fail(f"/run says pose_grid_bits {exact_bits} and {grid_bits}, expected 0 and {bits}")
    if exact_tf.shape != grid_tf.shape or exact_points.shape != grid_points.shape:
        fail(f"shapes differ: /tf {exact_tf.shape} {grid_tf.shape}, points {exact_points.shape} {grid_points.shape}")
    t_step, r_step = 2.0**-bits, 2.0 ** -(bits + 2)
    expected = np.concatenate(
        [on_grid(exact_tf[..., :3], t_step), on_grid(exact_tf[..., 3:], r_step)], axis=-1
    )
    off = np.argwhere(expected != grid_tf)
    if len(off):
        i = tuple(off[0])
        fail(f"/tf value {i}: exact {exact_tf[i]!r}, on the grid {grid_tf[i]!r}, expected {expected[i]!r}")
    # Values exactly half-way between two grid points: where the tie rule shows.
    ties = int(
        np.sum(np.abs(exact_tf[..., :3]) / t_step % 1.0 == 0.5)
        + np.sum(np.abs(exact_tf[..., 3:]) / r_step % 1.0 == 0.5)
    )
    if np.any(grid_points / t_step % 1.0 != 0.0):
        fail("a /robot/points coordinate is off the grid")
    # The exact record's points are f32 roundings of the same f64 positions.
    point_error = float(np.max(np.abs(grid_points - exact_points)))
    f32_ulp = float(np.max(np.spacing(np.abs(exact_points).astype(np.float32))))
    if point_error > t_step / 2 + f32_ulp:
        fail(f"a /robot/points coordinate is {point_error} m from the exact record's")
    print(
        json.dumps(
            {
                "messages": int(grid_tf.shape[0]),
                "values": int(grid_tf.size),
                "ties": ties,
                "max_translation_error_m": float(np.max(np.abs(grid_tf[..., :3] - exact_tf[..., :3]))),
                "max_rotation_error": float(np.max(np.abs(grid_tf[..., 3:] - exact_tf[..., 3:]))),
                "max_point_error_m": point_error,
                "max_norm_error": float(np.max(np.abs(np.linalg.norm(grid_tf[..., 3:], axis=-1) - 1.0))),
            }
        )
    )


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]))
