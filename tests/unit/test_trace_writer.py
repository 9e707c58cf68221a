"""TraceWriter keeps its chunk indexes on disk, and the file is the one mcap would write.

mcap's Writer keeps a ChunkIndex per chunk in memory until finish(); TraceWriter
swaps that list for `ChunkIndexSpill` so that a long recording's memory stays
flat (docs/BENCHMARKS.md "## Soak"). The swap must not change a single byte.
"""

from __future__ import annotations

import io
import random
from pathlib import Path

import pytest
from mcap.reader import make_reader

import orchestrator.trace.writer as trace
from orchestrator.trace.writer import TraceWriter

TOPICS = [f"cosim/t/{kind}/{i}/state" for kind in ("plant", "agent") for i in range(1, 6)]


class InMemoryChunkIndexes(list):
    """mcap's own way: a list in memory."""

    def close(self) -> None:
        pass


def write_trace(path: Path, steps: int) -> TraceWriter:
    rng = random.Random(7)
    writer = TraceWriter(path)
    for step in range(steps):
        for topic in TOPICS:
            data = b'{"step":%d,"q":%r,"qd":%r}' % (step, rng.random(), rng.random())
            writer.write(topic, data, step * 1_000_000)
    writer.finish()
    return writer


def test_spilled_chunk_indexes_give_the_same_file_as_mcaps_own_list(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    steps = 25_000  # ~250 k messages: ~15 chunks of 1 MiB
    spilled = write_trace(tmp_path / "spilled.mcap", steps)
    monkeypatch.setattr(trace, "ChunkIndexSpill", InMemoryChunkIndexes)
    in_memory = write_trace(tmp_path / "in_memory.mcap", steps)

    assert type(spilled._chunk_indexes).__name__ == "ChunkIndexSpill"
    assert isinstance(in_memory._chunk_indexes, InMemoryChunkIndexes)
    assert len(spilled._chunk_indexes) == len(in_memory._chunk_indexes) > 10
    assert (tmp_path / "spilled.mcap").read_bytes() == (tmp_path / "in_memory.mcap").read_bytes()

    with open(tmp_path / "spilled.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        assert len(summary.chunk_indexes) == len(in_memory._chunk_indexes)
        assert all(index.message_index_offsets for index in summary.chunk_indexes)
        steps_read = [int(m.log_time // 1_000_000) for _, _, m in reader.iter_messages(topics=[TOPICS[0]])]
    assert steps_read == list(range(steps))


def test_spill_round_trips_every_field() -> None:
    spill = trace.ChunkIndexSpill()
    indexes = [trace.ChunkIndex(message_start_time=i, message_end_time=i + 5, chunk_start_offset=100 * i,
                                chunk_length=99, message_index_offsets={1: 7 * i, 65535: 2**63},
                                message_index_length=40, compression="zstd" if i % 2 else "",
                                compressed_size=3 * i, uncompressed_size=2**40 + i) for i in range(50)]
    for index in indexes[:30]:
        spill.append(index)
    assert list(spill) == indexes[:30]
    for index in indexes[30:]:  # appending after a read goes on at the end
        spill.append(index)
    assert len(spill) == 50 and list(spill) == indexes
    spill.close()


def test_writer_refuses_an_mcap_without_the_list_it_replaces(monkeypatch: pytest.MonkeyPatch) -> None:
    original = trace.Writer.__init__

    def renamed(self: object, *args: object, **kwargs: object) -> None:
        original(self, *args, **kwargs)
        del self._Writer__chunk_indices  # type: ignore[attr-defined]

    monkeypatch.setattr(trace.Writer, "__init__", renamed)
    with pytest.raises(RuntimeError, match="chunk-index list"):
        TraceWriter(Path("unused.mcap"), stream=io.BytesIO())


class McapsOwnAppender:
    """mcap's own `Writer.add_message`, in place of `MessageAppender`."""

    def __init__(self, writer: trace.Writer) -> None:
        self._writer = writer

    def add(self, channel: int, log_ns: int, data: bytes, publish_ns: int, sequence: int) -> None:
        self._writer.add_message(channel_id=channel, log_time=log_ns, data=data,
                                 publish_time=publish_ns, sequence=sequence)


def test_the_fast_appender_writes_the_file_mcap_would(tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    steps = 25_000  # ~15 chunks: every chunk boundary and message index must fall where mcap's do
    write_trace(tmp_path / "fast.mcap", steps)
    monkeypatch.setattr(trace, "MessageAppender", McapsOwnAppender)
    write_trace(tmp_path / "mcap.mcap", steps)
    assert (tmp_path / "fast.mcap").read_bytes() == (tmp_path / "mcap.mcap").read_bytes()


def test_the_fast_appender_refuses_an_mcap_whose_internals_moved(monkeypatch: pytest.MonkeyPatch,
                                                                  tmp_path: Path) -> None:
    monkeypatch.delattr(trace.Writer, "_Writer__finalize_chunk")
    with pytest.raises(RuntimeError, match="internals changed"):
        TraceWriter(tmp_path / "x.mcap")
