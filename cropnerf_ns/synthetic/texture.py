"""Procedural 3D textures evaluated at surface points (so every view sees the same pattern)."""

from __future__ import annotations

import numpy as np

_PRIMES = (np.uint32(73856093), np.uint32(19349663), np.uint32(83492791))


def _mix_hash(h: np.ndarray) -> np.ndarray:
    """Scramble uint32 lattice hashes into a value in [0, 1)."""
    h = (h ^ (h >> np.uint32(15))) * np.uint32(0x2C1B3C6D)
    h = (h ^ (h >> np.uint32(12))) * np.uint32(0x297A2D39)
    h = h ^ (h >> np.uint32(15))
    return (h >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / (1 << 24))


def value_noise(points: np.ndarray, frequency: float, seed: int) -> np.ndarray:
    """Smooth value noise in [0, 1] at points (N, 3) in metres; ``frequency`` is cells per metre."""
    p = np.asarray(points, dtype=np.float64) * frequency
    base = np.floor(p)
    f = (p - base).astype(np.float32)
    f = f * f * (3.0 - 2.0 * f)
    cells = base.astype(np.int64).astype(np.uint32)
    hx, hy, hz = (cells[:, k] * _PRIMES[k] for k in range(3))
    salt = np.uint32((seed * 2654435761) & 0xFFFFFFFF)
    values = {}
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                h = (hx + _PRIMES[0] * np.uint32(dx)) ^ (hy + _PRIMES[1] * np.uint32(dy))
                values[dx, dy, dz] = _mix_hash(h ^ (hz + _PRIMES[2] * np.uint32(dz)) ^ salt)
    fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
    x00 = values[0, 0, 0] + (values[1, 0, 0] - values[0, 0, 0]) * fx
    x10 = values[0, 1, 0] + (values[1, 1, 0] - values[0, 1, 0]) * fx
    x01 = values[0, 0, 1] + (values[1, 0, 1] - values[0, 0, 1]) * fx
    x11 = values[0, 1, 1] + (values[1, 1, 1] - values[0, 1, 1]) * fx
    y0 = x00 + (x10 - x00) * fy
    y1 = x01 + (x11 - x01) * fy
    return y0 + (y1 - y0) * fz


def fractal_noise(points: np.ndarray, frequency: float, seed: int, octaves: int = 3) -> np.ndarray:
    """Sum of ``octaves`` value-noise layers (each twice the frequency, half the weight), in [0, 1]."""
    total = np.zeros(len(points), dtype=np.float32)
    norm = 0.0
    for octave in range(octaves):
        weight = 0.5**octave
        total += weight * value_noise(points, frequency * 2.0**octave, seed + 101 * octave)
        norm += weight
    return total / norm
