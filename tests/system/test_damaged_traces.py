"""Damaged traces are detected, not believed (issue 16, section 5).

Every damage here is made on a copy of the session's reference trace, at a
place found from the file's own summary (chunk and metadata indexes), and the
five trace tools are run as a user runs them: `inspect`, `plot`, `export`,
`diff` and `repair` (plus `filter`, which reads the same way).
"""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path

import pytest
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from orchestrator.cli import main
from orchestrator.errors import EXIT_DAMAGED
from orchestrator.trace.reader import TraceContents, iter_messages, iter_records
from orchestrator.trace.writer import TraceWriter


def chunk_ranges(trace: Path) -> list[tuple[int, int, int]]:
    """(start, end, messages) of every chunk: the summary's chunk indexes, and the chunks
    themselves as mcap's stream reader gives them, in the same order."""
    with open(trace, "rb") as f:
        summary = make_reader(f).get_summary()
    with open(trace, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert summary is not None and len(chunks) == len(summary.chunk_indexes) >= 3
    return [(index.chunk_start_offset, index.chunk_start_offset + index.chunk_length,
             sum(isinstance(r, Message) for r in breakup_chunk(chunk)))
            for index, chunk in zip(summary.chunk_indexes, chunks, strict=True)]


def messages_in(trace: Path) -> int:
    with open(trace, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    return summary.statistics.message_count


def damaged_copy(trace: Path, out: Path, at: int, flips: dict[int, int]) -> Path:
    data = bytearray(trace.read_bytes())
    for offset, mask in flips.items():
        data[at + offset] ^= mask
    out.write_bytes(bytes(data))
    return out


def run_tools(trace: Path, reference: Path, tmp: Path, capsys: pytest.CaptureFixture[str],
              only: tuple[str, ...] | None = None) -> dict[str, tuple[int, str, str]]:
    """Exit code, stdout and stderr of each trace tool (or those `only` names) on `trace`
    (in-process: a traceback would be an exception here and fail the test)."""
    commands = {
        "inspect": ["inspect", str(trace)],
        "plot": ["plot", str(trace), "--out", str(tmp / "figures")],
        "export": ["export", str(trace), "--out", str(tmp / "tables")],
        "diff": ["diff", str(reference), str(trace)],
        "repair": ["repair", str(trace), "--out", str(tmp / "fixed.mcap")],
        "filter": ["filter", str(trace), "--topic", "plant/*", "--out", str(tmp / "cut.mcap")],
        "layout": ["layout", str(trace), "--out", str(tmp / "layout.json")],  # exited 0 before
    }
    results = {}
    for name, argv in commands.items():
        if only is not None and name not in only:
            continue
        code = main(argv)
        captured = capsys.readouterr()
        results[name] = (code, captured.out, captured.err)
    return results


def assert_detected(results: dict[str, tuple[int, str, str]], start: int, end: int) -> None:
    where = f"chunk at bytes {start}-{end}"
    for name, (code, out, err) in results.items():
        if name == "repair":
            assert code == 0, err
            assert "was complete" not in out and f"DAMAGED: dropped the {where}" in out
            continue
        assert code == EXIT_DAMAGED, (name, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and where in lines[0], (name, err)


def assert_repaired(fixed: Path, total: int, lost: int) -> None:
    contents = TraceContents()
    read = sum(1 for _ in iter_records(fixed, contents, include_foreign=True))
    assert not contents.damaged and not contents.truncated
    assert read == messages_in(fixed) == total - lost
    assert not list(fixed.parent.glob(".*.partial"))


def test_64_flipped_bytes_in_a_chunk(reference: Path, tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    """Today: a ZstdError traceback from all five tools, and repair leaves an unfinished file."""
    start, end, lost = chunk_ranges(reference)[1]
    at = start + (end - start) * 3 // 10
    bad = damaged_copy(reference, tmp_path / "bad.mcap", at, {i: 0xFF for i in range(64)})
    # what mcap's own reader makes of it: a ZstdError, or, where the flipped bytes still
    # decompress, records it cannot place (a KeyError on a channel id that is not there)
    with pytest.raises((zstandard.ZstdError, KeyError)):
        with open(bad, "rb") as f:
            sum(1 for _ in make_reader(f).iter_messages())
    results = run_tools(bad, reference, tmp_path, capsys)
    assert_detected(results, start, end)
    assert f"{lost} messages" in results["inspect"][2]
    assert_repaired(tmp_path / "fixed.mcap", messages_in(reference), lost)


def silent_bit(trace: Path, start: int, end: int) -> int:
    """An offset in the chunk where one flipped bit still decompresses to records whose
    messages are all JSON: damage that only the chunk's CRC can see."""
    body = trace.read_bytes()[start + 9: end]
    chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
    original = chunk.data
    data_at = start + 9 + len(body) - len(original)  # the compressed records end the chunk
    for offset in range(len(original) // 2, len(original)):
        flipped = bytearray(original)
        flipped[offset] ^= 0x01
        chunk.data = bytes(flipped)
        try:
            records = breakup_chunk(chunk, validate_crc=False)
            messages = [r for r in records if isinstance(r, Message)]
            if messages and all(isinstance(json.loads(m.data), dict) for m in messages):
                return data_at + offset
        except (zstandard.ZstdError, ValueError, EOFError, struct.error, McapError):
            continue  # this flip is loud: look further
    pytest.fail("no silent bit found in the chunk")


def test_one_flipped_bit(reference: Path, tmp_path: Path,
                         capsys: pytest.CaptureFixture[str]) -> None:
    """Today: inspect reports the file as complete; repair says "was complete" and writes
    the changed data under a fresh CRC."""
    start, end, lost = chunk_ranges(reference)[2]
    bad = damaged_copy(reference, tmp_path / "bit.mcap", silent_bit(reference, start, end), {0: 0x01})
    results = run_tools(bad, reference, tmp_path, capsys, only=("inspect", "repair"))
    assert_detected(results, start, end)
    assert main(["inspect", str(bad), "--json"]) == EXIT_DAMAGED
    report = json.loads(capsys.readouterr().out)
    assert not report["complete"]
    assert report["damaged"] == [{"start": start, "end": end, "record": "chunk", "messages": lost,
                                  "error": report["damaged"][0]["error"]}]
    assert "crc" in report["damaged"][0]["error"].lower()
    assert_repaired(tmp_path / "fixed.mcap", messages_in(reference), lost)


def test_damaged_length_field_resumes_at_the_next_chunk(reference: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    """A chunk whose length is garbage: the next sound chunk is found and read on."""
    chunks = chunk_ranges(reference)
    start, _end, lost = chunks[1]
    bad = damaged_copy(reference, tmp_path / "len.mcap", start, {8: 0x40})  # length's top byte
    assert main(["inspect", str(bad), "--json"]) == EXIT_DAMAGED
    report = json.loads(capsys.readouterr().out)
    assert [(d["start"], d["end"], d["record"]) for d in report["damaged"]] == [
        (start, chunks[2][0], "record framing")]
    assert report["messages_read"] == messages_in(reference) - lost


def test_changed_metadata_fails_the_data_section_crc(reference: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """A byte changed outside every chunk (in the scenario record) is seen by the Data End CRC."""
    data = reference.read_bytes()
    at = data.index(b'"name": "default"') + len('"name": "')
    bad = damaged_copy(reference, tmp_path / "meta.mcap", at, {0: 0x01})  # default -> eefault
    assert main(["inspect", str(bad), "--json"]) == EXIT_DAMAGED
    report = json.loads(capsys.readouterr().out)
    assert [d["record"] for d in report["damaged"]] == ["data section"]
    assert report["messages_read"] == messages_in(reference)


def test_a_damaged_message_index_is_named_and_loses_nothing(reference: Path, tmp_path: Path,
                                                            capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 24 item 4. Before: "data section at bytes 8-... was skipped" and exit 4, though
    every message was read and repair kept them all. Now the index is named, and nothing lost."""
    with open(reference, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    index = summary.chunk_indexes[1]
    at = min(index.message_index_offsets.values())  # opcode, length, channel id, records' length
    bad = damaged_copy(reference, tmp_path / "index.mcap", at + 1 + 8 + 2 + 4 + 3, {0: 0x10})
    assert main(["inspect", str(bad), "--json"]) == EXIT_DAMAGED
    report = json.loads(capsys.readouterr().out)
    assert [(d["record"], d["messages"]) for d in report["damaged"]] == [("message index", 0)]
    assert report["damaged"][0]["start"] == at
    assert report["messages_read"] == messages_in(reference)
    assert main(["inspect", str(bad)]) == EXIT_DAMAGED
    err = capsys.readouterr().err
    assert "no message lost" in err and "data section at" not in err, err
    assert main(["repair", str(bad), "--out", str(tmp_path / "fixed.mcap")]) == 0
    out = capsys.readouterr().out
    assert "dropped the message index" in out and "no message lost" in out, out
    assert_repaired(tmp_path / "fixed.mcap", messages_in(reference), 0)

def lookalike(path: Path, bad_messages: dict[str, list[dict]], metadata: dict[str, str]) -> Path:
    """A small trace in our format with some messages or metadata records that do not fit."""
    writer = TraceWriter(path)
    for name, text in metadata.items():
        writer._writer.add_metadata(name, {"json": text})  # as given, valid JSON or not
    h = 0.001
    for step in range(50):
        t = step * h
        good = {"step": step, "t": t}
        writer.write("cosim/look/clock", json.dumps(good).encode(), step)
        writer.write("cosim/look/leader/state",
                     json.dumps({**good, "q": 0.0, "qd": 0.0, "u0": 0.0, "reference": 0.0}).encode(), step)
        writer.write("cosim/look/plant/1/state", json.dumps({**good, "q": 0.1, "qd": 0.0}).encode(), step)
        writer.write("cosim/look/plant/1/truth", json.dumps({**good, "f": 1.0}).encode(), step)
        writer.write("cosim/look/agent/1/control", json.dumps(
            {**good, "u": 1.0, "e1": 0.0, "e2": 0.0, "r": 0.0, "f_hat": 0.5, "W": [0.1, 0.2],
             "links": [{"from": 0, "fate": "delivered", "age": 0}]}).encode(), step)
    for topic, messages in bad_messages.items():
        for message in messages:
            writer.write(topic, json.dumps(message).encode(), 10**6)
    writer.finish()
    return path


BAD = {  # at steps the good messages also hold: a tool that believed them would use them
    "cosim/look/plant/1/state": [{"step": 10, "t": 0.01, "q": None, "qd": 0.0},
                                 {"step": 11, "t": 0.011, "q": "0.1", "qd": 0.0}],
    "cosim/look/leader/state": [{"step": 12, "t": None, "q": 0.0, "qd": 0.0}],
    "cosim/look/agent/1/control": [{"step": 13, "t": 0.013, "e1": 0, "e2": 0, "r": 0, "f_hat": 0.0,
                                    "W": [0.1, 0.2]},  # no torque u (every other signal is optional)
                                   {"step": 14, "t": 0.014, "u": 1.0, "e1": 0, "e2": 0, "r": 0,
                                    "f_hat": "x", "W": [0.1, None]}],
    "cosim/look/plant/1/truth": [{"step": "15", "t": 0.015, "f": 1.0}],
}


def test_lookalike_with_null_and_string_fields(tmp_path: Path,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    """Today: a TypeError traceback from inspect (None - q_0), KeyError 'f_hat' from plot."""
    trace = lookalike(tmp_path / "look.mcap", BAD, {})
    n_bad = sum(len(v) for v in BAD.values())
    assert main(["inspect", str(trace), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["skipped"]["malformed_messages"] == n_bad
    assert report["metrics"]["steps"] == 50
    assert main(["inspect", str(trace)]) == 0
    assert f"skipped {n_bad} messages that do not fit" in capsys.readouterr().out
    assert main(["plot", str(trace), "--out", str(tmp_path / "figs")]) == 0
    out = capsys.readouterr().out
    assert len(list((tmp_path / "figs").glob("*.png"))) == 5 and f"{n_bad} messages" in out


def test_malformed_metadata_does_not_hide_the_messages(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Today: a metadata record that is not JSON stops the pass: a complete file reads as 0
    messages."""
    trace = lookalike(tmp_path / "meta.mcap", {}, {"run": "{not json", "scenario": "[1, 2]",
                                                   "seeds": json.dumps({"seed": 3})})
    contents = TraceContents()
    n = sum(1 for _ in iter_messages(trace, contents))
    assert n == contents.messages == 250 and not contents.truncated
    assert sorted(contents.malformed_metadata) == ["run", "scenario"]
    assert contents.metadata == {"seeds": {"seed": 3}}
    assert main(["inspect", str(trace), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["messages_read"] == 250 and report["complete"]
    assert report["metadata"] == {"seeds": {"seed": 3}}


def test_sound_trace_reads_as_sound(reference: Path) -> None:
    """The checks find nothing on a good trace."""
    contents = TraceContents()
    assert sum(1 for _ in iter_records(reference, contents)) == messages_in(reference)
    assert not contents.damaged and not contents.truncated and contents.error is None


def test_a_selection_inside_damaged_chunks_is_reported_as_damage(reference: Path, tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 24 item 20: a --from/--to window that lies inside a damaged chunk was reported as
    "no message matches" (exit 2, bad input) by filter and inspect, as if the run had none."""
    with open(reference, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    index = summary.chunk_indexes[1]
    start, end = index.chunk_start_offset, index.chunk_start_offset + index.chunk_length
    bad = damaged_copy(reference, tmp_path / "bad.mcap", start + (end - start) // 3,
                       {i: 0xFF for i in range(64)})
    t_from = index.message_start_time / 1e9 + 0.002  # well inside the chunk's steps
    t_to = index.message_end_time / 1e9 - 0.002
    assert t_to > t_from
    window = ["--from", f"{t_from:.4f}", "--to", f"{t_to:.4f}"]
    for argv in (["inspect", str(bad), *window],
                 ["filter", str(bad), *window, "--out", str(tmp_path / "cut.mcap")]):
        assert main(argv) == EXIT_DAMAGED, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "the damaged parts may hold it" in err[0], err
        assert f"chunk at bytes {start}-{end}" in err[0], err
    # the same window of the sound trace is not empty: the rule is only about what is missing
    assert main(["inspect", str(reference), *window]) == 0
    capsys.readouterr()
