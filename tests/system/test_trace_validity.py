"""Traces are readable by others: validators this project did not write, and every
message validates against its channel's JSON schema. Checked on the traces of both
kinds of run, a repaired one and one cut by `cosim filter`.

pymcap-cli's doctor flags SUMMARY_OFFSET_WITHOUT_GROUP on every file the official mcap
Python writer finishes: it writes a Summary Offset for the attachment-index group even
when that group is empty (group_length 0). The MCAP spec does not require groups to be
non-empty, so this code alone is ignored, and only when the offset really is empty
(docs/TRACES.md).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
from mcap.records import SummaryOffset
from mcap.stream_reader import StreamReader

from orchestrator.trace.cut import cut_trace
from orchestrator.trace.reader import TraceContents, iter_records, read_metadata
from orchestrator.trace.repair import repair
from tests.helpers.cosim import REPO, truncate

NODE_DIR = REPO / "build" / "node"
NODE_SCRIPT = r"""// Validate an MCAP file with Foxglove's TypeScript reader (@mcap/core):
// the indexed reader (summary, chunk indexes, every message via the index) and
// the stream reader (every record in order, CRCs checked), and both must agree.
// Usage: node validate_mcap.mjs FILE, with @mcap/core and @foxglove/wasm-zstd installed beside it.
import { readFile, open } from "node:fs/promises";
import { createRequire } from "node:module";

const require = createRequire(import.meta.url);  // resolves from the folder of this script
const { McapIndexedReader, McapStreamReader } = require("@mcap/core");

const file = process.argv[2];
const zstd = require("@foxglove/wasm-zstd");
await zstd.isLoaded;
const decompressHandlers = { zstd: (data, size) => zstd.decompress(data, Number(size)) };

const handle = await open(file, "r");
const readable = {
  size: async () => BigInt((await handle.stat()).size),
  read: async (offset, length) => {
    const buffer = new Uint8Array(Number(length));
    await handle.read(buffer, 0, Number(length), Number(offset));
    return buffer;
  },
};
const indexed = await McapIndexedReader.Initialize({ readable, decompressHandlers });
let viaIndex = 0;
for await (const _message of indexed.readMessages()) viaIndex++;
const stats = indexed.statistics;
await handle.close();

const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
stream.append(await readFile(file));
let viaStream = 0, footer = false, record;
while ((record = stream.nextRecord()) !== undefined) {
  if (record.type === "Message") viaStream++;
  if (record.type === "Footer") footer = true;
}
const problems = [];
if (!stream.done()) problems.push("stream reader did not reach the end magic");
if (!footer) problems.push("no footer");
if (stats && Number(stats.messageCount) !== viaIndex) {
  problems.push(`statistics: ${stats.messageCount} messages, index: ${viaIndex}`);
}
if (viaIndex !== viaStream) {
  problems.push(`indexed reader: ${viaIndex} messages, stream reader: ${viaStream}`);
}
console.log(JSON.stringify({
  file, messages: viaStream, channels: indexed.channelsById.size,
  chunks: indexed.chunkIndexes.length, metadata: indexed.metadataIndexes.length, problems,
}));
process.exit(problems.length ? 1 : 0);
"""


@pytest.fixture(scope="module")
def traces(reference: Path, distributed: Path,
           tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("repaired")
    fixed = folder / "fixed.mcap"
    repair(truncate(distributed, folder / "cut.mcap"), fixed)
    filtered = folder / "filtered.mcap"  # `cosim filter`
    cut_trace(distributed, filtered, "agent/*", 0.2, 0.6)
    return {"reference": reference, "distributed": distributed, "repaired": fixed,
            "filtered": filtered}


def empty_summary_offsets(path: Path) -> list[int]:
    with open(path, "rb") as f:
        return [r.group_opcode for r in StreamReader(f).records
                if isinstance(r, SummaryOffset) and r.group_length == 0]


@pytest.mark.parametrize("kind", ["reference", "distributed", "repaired", "filtered"])
def test_pymcap_cli_doctor(kind: str, traces: dict[str, Path]) -> None:
    doctor = str(Path(sys.executable).parent / "pymcap-cli")
    if not Path(doctor).exists():
        pytest.skip("pymcap-cli not installed (pip install pymcap-cli)")
    done = subprocess.run([doctor, "doctor", "--format", "jsonl", str(traces[kind])],
                          capture_output=True, text=True)
    lines = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    errors = [f for f in lines if f.get("type") == "finding"
              and f.get("severity") in ("error", "warning")]
    ignored_codes = {"SUMMARY_OFFSET_WITHOUT_GROUP"}
    if read_metadata(traces[kind])["run"]["timeline"]["publish_time"].startswith("wall clock"):
        # our convention, not a defect: log time is simulated time, publish time the wall clock of
        # arrival, so every recorded message is "published" after it is "logged" (docs/TRACES.md)
        ignored_codes.add("MESSAGE_PUBLISH_TIME_AFTER_LOG_TIME")
    assert [f for f in errors if f["code"] not in ignored_codes] == []
    if any(f["code"] == "SUMMARY_OFFSET_WITHOUT_GROUP" for f in errors):
        assert empty_summary_offsets(traces[kind]) == [10]  # ATTACHMENT_INDEX, empty
    assert any(f.get("type") == "summary" and f.get("complete") for f in lines)


@pytest.fixture(scope="module")
def node_validator() -> list[str]:
    node, npm = shutil.which("node"), shutil.which("npm")
    if not node or not npm:
        pytest.skip("node/npm not installed")
    NODE_DIR.mkdir(parents=True, exist_ok=True)
    if not (NODE_DIR / "node_modules" / "@mcap" / "core").exists():
        done = subprocess.run([npm, "install", "--prefix", str(NODE_DIR), "--no-audit",
                               "--no-fund", "@mcap/core", "@foxglove/wasm-zstd"],
                              capture_output=True, text=True)
        if done.returncode != 0:
            pytest.skip(f"npm install @mcap/core failed: {done.stderr.strip()[-200:]}")
    script = NODE_DIR / "validate_mcap.mjs"
    script.write_text(NODE_SCRIPT)
    return [node, str(script)]


@pytest.mark.parametrize("kind", ["reference", "distributed", "repaired", "filtered"])
def test_foxglove_mcap_core(kind: str, traces: dict[str, Path], node_validator: list[str]) -> None:
    done = subprocess.run([*node_validator, str(traces[kind])], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
    assert json.loads(done.stdout)["problems"] == []


@pytest.mark.parametrize("kind", ["reference", "distributed", "filtered"])
def test_messages_match_schemas(kind: str, traces: dict[str, Path]) -> None:
    contents = TraceContents()
    validators: dict[int, jsonschema.protocols.Validator] = {}
    n = 0
    for _topic, record in iter_records(traces[kind], contents):
        channel = contents.channels[record.channel_id]
        assert channel.message_encoding == "json"
        validator = validators.get(channel.schema_id)
        if validator is None:
            schema = contents.schemas[channel.schema_id]
            assert schema.encoding == "jsonschema"
            body = json.loads(schema.data)
            validator = validators[channel.schema_id] = jsonschema.Draft202012Validator(body)
        validator.validate(json.loads(record.data))
        n += 1
    assert n > (3000 if kind == "filtered" else 20000) and not contents.truncated
