"""A chunk's records, decompressed only as far as a chunk of this project's recorder can reach.

mcap's own reader trusts a chunk: `zstandard.decompress` sizes its output from the zstd frame's
header, so 66 KB of compressed zeros that say "2 GiB" take 2 GiB of memory, and a chunk that
declares 1 KiB is decompressed in full all the same. Here a chunk that declares more than
`MAX_CHUNK_BYTES` is refused unread, and its data is decompressed in bounded pieces up to what it
declares: one byte more is damage, and so is one byte less, or a record that runs past the end.
"""

from __future__ import annotations

import io
import struct
import zlib

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, McapRecord, Message, Schema
from mcap.stream_reader import CRCValidationError

from orchestrator.trace.contract import MAX_CHUNK_BYTES

PIECE = 1024 * 1024  # [bytes] decompressed at a time


class ChunkRefused(ValueError):
    """A chunk that is not what a chunk of a trace can be: its data is not read further."""


def _zstd(data: bytes, declared: int) -> bytes:
    out = bytearray()
    with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data), read_across_frames=True) as reader:
        while len(out) <= declared:
            piece = reader.read(min(PIECE, declared + 1 - len(out)))
            if not piece:
                break
            out += piece
    return bytes(out)


def _lz4(data: bytes, declared: int) -> bytes:
    decompressor = lz4.frame.LZ4FrameDecompressor()
    return bytes(decompressor.decompress(data, max_length=declared + 1))


def chunk_data(chunk: Chunk) -> bytes:
    """The chunk's uncompressed records, checked against its declared size and CRC."""
    declared = chunk.uncompressed_size
    if declared > MAX_CHUNK_BYTES:
        raise ChunkRefused(f"declares {declared} bytes uncompressed, more than the {MAX_CHUNK_BYTES} "
                           f"a chunk of this project's traces can hold")
    if chunk.compression == "zstd":
        data = _zstd(chunk.data, declared)
    elif chunk.compression == "lz4":
        data = _lz4(chunk.data, declared)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ChunkRefused(f"unknown compression {chunk.compression[:40]!r}")
    if len(data) > declared:
        raise ChunkRefused(f"decompresses to more than the {declared} bytes it declares")
    if len(data) < declared:
        raise ChunkRefused(f"decompresses to {len(data)} bytes, not the {declared} it declares")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise CRCValidationError(expected=chunk.uncompressed_crc, actual=zlib.crc32(data), record=chunk)
    return data


def chunk_records(chunk: Chunk) -> list[McapRecord]:
    """The schemas, channels and messages of a chunk (mcap's `breakup_chunk`, bounded)."""
    data = chunk_data(chunk)
    records: list[McapRecord] = []
    view = memoryview(data)
    at = 0
    while at < len(data):
        if at + 9 > len(data):
            raise ChunkRefused(f"a record header runs past the chunk's end at byte {at}")
        opcode, length = struct.unpack_from("<BQ", data, at)
        if at + 9 + length > len(data):
            raise ChunkRefused(f"a record of {length} bytes runs past the chunk's end at byte {at}")
        body = ReadDataStream(io.BytesIO(view[at + 9: at + 9 + length]))
        if opcode == Opcode.MESSAGE:
            records.append(Message.read(body, length))
        elif opcode == Opcode.CHANNEL:
            records.append(Channel.read(body))
        elif opcode == Opcode.SCHEMA:
            records.append(Schema.read(body))
        at += 9 + length  # another record kind inside a chunk: skipped by its length, as mcap does
    return records
