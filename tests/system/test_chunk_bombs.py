"""A chunk that expands without bound is damage, named and skipped (issue 33).

Into a copy of the session's reference trace goes, before its Data End record, one zstd chunk of
2 GiB of zeros (about 66 KB compressed, the frame's header saying 2 GiB), declaring either its
true size or 1 KiB; and, in place of one real chunk's data, compressed bytes that are garbage.
Every trace tool is run on each, as a user runs it, in a child whose peak memory is measured:
before, `inspect`, `export` and `repair` ran for minutes on the first bomb and `inspect --json`
took 1 GiB on the second.
"""

from __future__ import annotations

import io
import json
import random
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import pytest
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from orchestrator.errors import EXIT_DAMAGED
from orchestrator.trace.reader import TraceContents, iter_records
from tests.helpers.cosim import REPO

BOMB_BYTES = 2 * 1024**3
MIB = 1024 * 1024
MEMORY_LIMIT_KIB = 1024 * 1024  # 1 GiB, as ru_maxrss counts it
# The child runs one tool and reports its own child's peak resident memory (ru_maxrss, KiB).
MEASURED = ("import resource, subprocess, sys\n"
            "done = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
            "print(done.returncode); print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
            "sys.stderr.write(done.stdout + '\\0' + done.stderr)\n")


@pytest.fixture(scope="module")
def zeros_bomb() -> tuple[bytes, int]:
    """2 GiB of zeros as one zstd frame whose header says 2 GiB, and the zeros' CRC."""
    compressor = zstandard.ZstdCompressor(level=3).compressobj(size=BOMB_BYTES)
    zeros, crc, parts = bytes(MIB), 0, []
    for _ in range(BOMB_BYTES // MIB):
        parts.append(compressor.compress(zeros))
        crc = zlib.crc32(zeros, crc)
    parts.append(compressor.flush())
    return b"".join(parts), crc


def chunk_record(data: bytes, declared: int, crc: int, compression: bytes = b"zstd") -> bytes:
    body = (struct.pack("<QQQI", 0, 0, declared, crc) + struct.pack("<I", len(compression))
            + compression + struct.pack("<Q", len(data)) + data)
    return struct.pack("<BQ", Opcode.CHUNK, len(body)) + body


def records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of every record of a sound MCAP file, in file order."""
    found, at = [], 8
    while at + 9 <= len(data) - 8:
        opcode, length = struct.unpack_from("<BQ", data, at)
        found.append((opcode, at, at + 9 + length))
        at += 9 + length
    return found


def messages_of(trace: Path) -> int:
    """The messages in a sound trace, as its Statistics record counts them."""
    with open(trace, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    return summary.statistics.message_count


def messages_in_chunk(trace: Path, start: int, end: int) -> int:
    """The messages of the (sound) chunk at [start, end), as mcap's own reader breaks it up."""
    with open(trace, "rb") as f:
        f.seek(start + 9)
        chunk = Chunk.read(ReadDataStream(io.BytesIO(f.read(end - start - 9))))
    return sum(isinstance(r, Message) for r in breakup_chunk(chunk, validate_crc=True))


def with_bomb(reference: Path, out: Path, declared: int, bomb: tuple[bytes, int]) -> tuple[Path, int, int]:
    """The reference with the bomb inserted before Data End; the bomb's byte range."""
    data = reference.read_bytes()
    data_end = next(start for opcode, start, _end in records(data) if opcode == Opcode.DATA_END)
    chunk = chunk_record(bomb[0], declared, bomb[1])
    out.write_bytes(data[:data_end] + chunk + data[data_end:])
    return out, data_end, data_end + len(chunk)


def with_garbage(reference: Path, out: Path) -> tuple[Path, int, int]:
    """The reference with the compressed data of its second chunk replaced by random bytes (the
    zstd magic first, so that it is taken for a zstd frame); that chunk's byte range."""
    data = bytearray(reference.read_bytes())
    _opcode, start, end = [r for r in records(bytes(data)) if r[0] == Opcode.CHUNK][1]
    (length,) = struct.unpack_from("<I", data, start + 9 + 28)  # the compression's name
    data_at = start + 9 + 28 + 4 + length + 8
    garbage = zstandard.FRAME_HEADER + random.Random(33).randbytes(end - data_at - 4)
    data[data_at:end] = garbage
    out.write_bytes(bytes(data))
    return out, start, end


def run_measured(*argv: str) -> tuple[int, int, str, str]:
    """Exit code, peak memory [KiB], stdout and stderr of `cosim ARGV` in a child of its own."""
    done = subprocess.run([sys.executable, "-c", MEASURED, sys.executable, "-m", "orchestrator.cli",
                           *argv], cwd=REPO, capture_output=True, text=True, timeout=1800)
    code, peak = done.stdout.split()
    out, _, err = done.stderr.partition("\0")
    return int(code), int(peak), out, err


def assert_every_tool_skips(trace: Path, reference: Path, start: int, end: int, tmp: Path,
                            kept: int) -> None:
    where = f"chunk at bytes {start}-{end}"
    tools = {
        "inspect": ["inspect", str(trace)],
        "inspect --json": ["inspect", str(trace), "--json"],
        "export": ["export", str(trace), "--out", str(tmp / "tables")],
        "filter": ["filter", str(trace), "--topic", "plant/*", "--out", str(tmp / "cut.mcap")],
        "diff": ["diff", str(reference), str(trace)],
        "plot": ["plot", str(trace), "--out", str(tmp / "figures")],
        "layout": ["layout", str(trace), "--out", str(tmp / "layout.json")],
        "repair": ["repair", str(trace), "--out", str(tmp / "fixed.mcap")],
    }
    for name, argv in tools.items():
        code, peak, out, err = run_measured(*argv)
        assert peak < MEMORY_LIMIT_KIB, (name, peak)
        assert "Traceback" not in err, (name, err)
        if name == "repair":  # mending is its job: exit 0, and its first line says what it dropped
            assert code == 0, (name, err)
            assert f"DAMAGED: dropped the {where}" in out.splitlines()[0], out
            continue
        assert code == EXIT_DAMAGED, (name, code, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "DAMAGED: " in lines[0] and where in lines[0], (name, err)
        if name == "inspect":  # and the counts of the rest of the trace
            assert "plant/1/state" in out and "1000" in out, out
        if name == "inspect --json":
            report = json.loads(out)
            assert report["messages_read"] == kept
            assert [d["start"] for d in report["damaged"]] == [start]
    contents = TraceContents()
    assert sum(1 for _ in iter_records(tmp / "fixed.mcap", contents, include_foreign=True)) == kept
    assert not contents.damaged and not contents.truncated


@pytest.mark.parametrize("declared", [BOMB_BYTES, 1024], ids=["declares-2GiB", "declares-1KiB"])
def test_a_zstd_bomb_is_named_and_skipped(reference: Path, tmp_path: Path, declared: int,
                                          zeros_bomb: tuple[bytes, int]) -> None:
    assert len(zeros_bomb[0]) < 100_000  # 2 GiB of zeros, as compressed
    bomb, start, end = with_bomb(reference, tmp_path / "bomb.mcap", declared, zeros_bomb)
    assert_every_tool_skips(bomb, reference, start, end, tmp_path, messages_of(reference))


def test_garbage_compressed_bytes_are_named_and_skipped(reference: Path, tmp_path: Path) -> None:
    bad, start, end = with_garbage(reference, tmp_path / "garbage.mcap")
    lost = messages_in_chunk(reference, start, end)
    assert lost > 0
    # every other chunk's messages are kept
    assert_every_tool_skips(bad, reference, start, end, tmp_path, messages_of(reference) - lost)
