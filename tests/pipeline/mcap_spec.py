"""The MCAP spec's CRCs, read by the tests alone (no project code): shared by
tests/pipeline/test_bag_integrity.py and test_record_integrity.py."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import zstandard
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

OP_CHUNK, OP_DATA_END, OP_FOOTER, OP_METADATA, OP_STATISTICS = 0x06, 0x0F, 0x02, 0x0C, 0x0B


def records(data: bytes) -> list[tuple[int, int, bytes]]:
    """(offset, opcode, body) of every top-level record after the leading magic."""
    out, pos = [], 8
    while pos < len(data) - 8:
        op = data[pos]
        (length,) = struct.unpack_from('<Q', data, pos + 1)
        out.append((pos, op, data[pos + 9:pos + 9 + length]))
        pos += 9 + length
        if op == OP_FOOTER:
            break
    return out


def chunk_parts(body: bytes) -> tuple[int, int, str, int, bytes]:
    """A chunk record's uncompressed size, stored CRC, compression, data offset, data."""
    usize, crc = struct.unpack_from('<QI', body, 16)
    (clen,) = struct.unpack_from('<I', body, 28)
    compression = body[32:32 + clen].decode()
    (rlen,) = struct.unpack_from('<Q', body, 32 + clen)
    return usize, crc, compression, 40 + clen, body[40 + clen:40 + clen + rlen]


def decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == '':
        return data
    assert compression == 'zstd', compression
    return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)


def crc_fields(mcap: Path) -> list[tuple[str, int, int]]:
    """(what, stored, computed) for each CRC of an MCAP file, by the spec: a chunk's is
    over its uncompressed records, DataEnd's over every byte before it (magic included),
    the Footer's from the summary's start through the Footer's summary_offset_start."""
    data = mcap.read_bytes()
    out = []
    for pos, op, body in records(data):
        if op == OP_CHUNK:
            usize, crc, comp, _, stored = chunk_parts(body)
            out.append((f'chunk@{pos}', crc, zlib.crc32(decompress(comp, stored, usize))))
        elif op == OP_DATA_END:
            out.append(('data section', struct.unpack_from('<I', body)[0],
                        zlib.crc32(data[:pos])))
        elif op == OP_FOOTER:
            start, _, crc = struct.unpack_from('<QQI', body)
            out.append(('summary', crc, zlib.crc32(data[start or pos:pos + 9 + 16])))
    return out


def assert_real_crcs(mcap: Path) -> None:
    """Every CRC is there (nonzero), right, and the mcap package's readers agree."""
    fields = crc_fields(mcap)
    kinds = {what.split('@')[0] for what, _, _ in fields}
    assert kinds == {'chunk', 'data section', 'summary'}, fields
    for what, stored, computed in fields:
        assert stored != 0 and stored == computed, (mcap, what, stored, computed)
    with mcap.open('rb') as f:
        assert sum(1 for _ in StreamReader(f, validate_crcs=True).records) > 0
    with mcap.open('rb') as f:
        assert sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages()) > 0
