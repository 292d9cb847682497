#!/usr/bin/env python3
"""Another draw of a weight file's int8 rounding (README, *The spatial loss is the rounding's draw*).

    python3 results/scripts/int8_draw.py F16_OR_F32_FILE OUT SEED

Writes OUT as an int8 weight file (header value type 2: per row an f32 scale, then the row's
signed bytes; one-row tensors as f16) whose per-row scale is the row's largest magnitude over 127
times a factor drawn uniformly from [1, 1.02) (numpy's default_rng(SEED)): the same
round-to-nearest error as `vla-lab weights convert --dtype i8`, another realisation of which
values round up and which down. SEED 0 draws no factor and gives `weights convert`'s bytes
exactly. Needs numpy. Reads files of value type 0 (f32) or 1 (f16) only.
"""
import struct
import sys

import numpy as np

FNV_OFFSET, FNV_PRIME, MASK = 0xCBF29CE484222325, 0x100000001B3, (1 << 64) - 1


def tensors(raw):
    code, json_len = struct.unpack_from('<II', raw, 12)
    if raw[:8] != b'VLAWGT\0\0' or code not in (0, 1):
        sys.exit(f'not an f32 or f16 weight file (magic {raw[:8]!r}, value type {code})')
    at = 20 + json_len
    (count,) = struct.unpack_from('<I', raw, at)
    at += 4
    for _ in range(count):
        (name_len,) = struct.unpack_from('<H', raw, at)
        name = raw[at + 2:at + 2 + name_len]
        at += 2 + name_len
        rows, cols = struct.unpack_from('<II', raw, at)
        at += 8
        dt, size = (np.float32, 4) if code == 0 else (np.float16, 2)
        yield name, rows, cols, np.frombuffer(raw, dt, rows * cols, at).astype(np.float32).reshape(rows, cols)
        at += size * rows * cols


def main(src, dst, seed):
    raw = open(src, 'rb').read()
    rng = np.random.default_rng(seed)
    (json_len,) = struct.unpack_from('<I', raw, 16)
    out = bytearray(raw[:12]) + struct.pack('<I', 2) + raw[16:20 + json_len + 4]
    for name, rows, cols, w in tensors(raw):
        out += struct.pack('<H', len(name)) + name + struct.pack('<II', rows, cols)
        if rows == 1:
            out += w.astype(np.float16).tobytes()
            continue
        for row in w:
            scale = np.float32(np.abs(row).max()) / np.float32(127.0)
            if seed:
                scale = np.float32(scale * (1 + 0.02 * rng.random()))
            q = row / scale if scale else np.zeros_like(row)
            # Rust's f32::round: ties away from zero.
            q = np.clip(np.sign(q) * np.floor(np.abs(q) + np.float32(0.5)), -127, 127).astype(np.int8)
            out += struct.pack('<f', scale) + q.tobytes()
    h = FNV_OFFSET
    for byte in out:
        h = ((h ^ byte) * FNV_PRIME) & MASK
    open(dst, 'wb').write(bytes(out) + struct.pack('<Q', h))


if __name__ == '__main__':
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]))
