"""A compact wire format for recorded motion: (frames, nbody, 7) poses as bytes.

Positions are quantised to 0.1 mm in int16 (range +-3.2 m), quaternions to 1/32767 in int16;
each frame is stored as its difference from the previous one (static bodies become zeros),
and the whole is zlib-compressed behind a 12-byte header (``AKM1``, frames, nbody). A typical
move_to (about 4 s at 31 frames/s, 30-40 bodies) encodes to a few kB per simulated second;
``bench/bench_arm_sim.py`` prints the measured figure.

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np
from numpy.typing import ArrayLike, NDArray

MAGIC = b"AKM1"
POS_SCALE = 1e4  # int16 units per metre
QUAT_SCALE = 32767.0


def encode(frames: ArrayLike) -> bytes:
    """Quantise, delta-code along time and compress ``frames`` of shape (frames, nbody, 7)."""
    poses = np.asarray(frames, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[2] != 7:
        raise ValueError(f"expected (frames, nbody, 7), got {poses.shape}")
    q = np.empty(poses.shape, dtype=np.int16)
    q[..., :3] = np.clip(np.rint(poses[..., :3] * POS_SCALE), -32767, 32767)
    q[..., 3:] = np.clip(np.rint(poses[..., 3:] * QUAT_SCALE), -32767, 32767)
    delta = np.diff(q, axis=0, prepend=np.zeros_like(q[:1]))  # int16 wraps; decode's cumsum unwraps
    header = MAGIC + struct.pack("<II", poses.shape[0], poses.shape[1])
    return header + zlib.compress(delta.astype("<i2").tobytes(), 6)


def decode(blob: bytes) -> NDArray[np.float32]:
    """The float32 (frames, nbody, 7) array ``encode`` was given, to 0.1 mm and 3e-5."""
    if blob[:4] != MAGIC:
        raise ValueError("not an askloop motion blob")
    n_frames, n_body = struct.unpack("<II", blob[4:12])
    delta = np.frombuffer(zlib.decompress(blob[12:]), dtype="<i2").reshape(n_frames, n_body, 7)
    q = np.cumsum(delta, axis=0, dtype=np.int16)
    out = q.astype(np.float32)
    out[..., :3] /= POS_SCALE
    out[..., 3:] /= QUAT_SCALE
    return out
