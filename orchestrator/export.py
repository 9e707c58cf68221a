"""`cosim export`: a trace as one table per message kind (CSV, or Parquet via pyarrow).

Each table has `t` first, then `node` where the topic names one, then one
column per field: arrays as W_1..W_n, link decisions as link_<from>_fate /
link_<from>_age. Rows are streamed to disk as they are read; a column first
seen late (another node's in-neighbour) is added at the end and earlier rows
are padded with empty cells when the file is closed.
"""

from __future__ import annotations

import csv
import json
import re
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from orchestrator.trace import topic_kind
from orchestrator.tracefile import TraceContents, iter_messages

TABLE_NAMES = {"event": "events", "count": "counts"}
_NODE = re.compile(r"/(?:plant|agent)/(\d+)/")


def flatten(message: dict[str, Any]) -> Iterator[tuple[str, Any]]:
    """(column, scalar) pairs of one message, in field order."""
    for key, value in message.items():
        if isinstance(value, list):
            for i, item in enumerate(value, 1):
                if isinstance(item, dict) and "from" in item:
                    source = item["from"]
                    for sub, sub_value in item.items():
                        if sub != "from":
                            yield f"link_{source}_{sub}", sub_value
                elif isinstance(item, dict | list):
                    yield f"{key}_{i}", json.dumps(item, sort_keys=True)
                else:
                    yield f"{key}_{i}", item
        elif isinstance(value, dict):
            yield key, json.dumps(value, sort_keys=True)
        else:
            yield key, value


def node_of(topic: str) -> int | None:
    match = _NODE.search(topic)
    return int(match.group(1)) if match else None


class CsvTable:
    """One kind's CSV file; the header is written last, once every column is known."""

    def __init__(self, path: Path, with_node: bool) -> None:
        self.path = path
        self.body_path = path.with_name(f".{path.name}.body")
        self._body: IO[str] = open(self.body_path, "w", newline="")  # noqa: SIM115
        self._writer = csv.writer(self._body, lineterminator="\n")
        self.columns = ["t", "node"] if with_node else ["t"]
        self.index = {name: i for i, name in enumerate(self.columns)}
        self.widths: list[tuple[int, int]] = []  # (rows, width) runs, widths only grow
        self.rows = 0

    def add(self, node: int | None, message: dict[str, Any]) -> None:
        row: list[Any] = [None] * len(self.columns)
        if node is not None:
            row[1] = node
        index = self.index
        for name, value in flatten(message):
            i = index.get(name)
            if i is None:
                i = index[name] = len(self.columns)
                self.columns.append(name)
                row.append(None)
            row[i] = value
        width = len(row)
        if self.widths and self.widths[-1][1] == width:
            self.widths[-1] = (self.widths[-1][0] + 1, width)
        else:
            self.widths.append((1, width))
        self._writer.writerow(row)
        self.rows += 1

    def close(self) -> Path:
        self._body.close()
        final = len(self.columns)
        with open(self.path, "w", newline="") as out:
            csv.writer(out, lineterminator="\n").writerow(self.columns)
            with open(self.body_path, newline="") as body:
                if all(width == final for _rows, width in self.widths):
                    shutil.copyfileobj(body, out, 1 << 20)
                else:
                    self._pad(body, out, final)
        self.body_path.unlink()
        return self.path

    def _pad(self, body: IO[str], out: IO[str], final: int) -> None:
        reader, writer = csv.reader(body), csv.writer(out, lineterminator="\n")
        for rows, width in self.widths:
            pad = [""] * (final - width)
            for _ in range(rows):
                writer.writerow(next(reader) + pad)


def export_csv(trace: Path, out: Path) -> tuple[dict[str, Path], TraceContents]:
    """Write <kind>.csv files into `out`; returns {table: path} and what the read found."""
    out.mkdir(parents=True, exist_ok=True)
    contents = TraceContents()
    tables: dict[str, CsvTable] = {}
    by_topic: dict[str, tuple[CsvTable, int | None] | None] = {}
    try:
        for topic, message in iter_messages(trace, contents):
            target = by_topic.get(topic, False)
            if target is False:
                target = by_topic[topic] = _table_for(topic, out, tables)
            if target is not None and isinstance(message, dict):
                target[0].add(target[1], message)
    finally:
        paths = {name: table.close() for name, table in tables.items()}
    return paths, contents


def _table_for(topic: str, out: Path, tables: dict[str, CsvTable]
               ) -> tuple[CsvTable, int | None] | None:
    kind = topic_kind(topic)
    if kind is None:
        return None
    name = TABLE_NAMES.get(kind, kind)
    node = node_of(topic)
    if name not in tables:
        tables[name] = CsvTable(out / f"{name}.csv", with_node=node is not None)
    return tables[name], node


def export_parquet(trace: Path, out: Path) -> tuple[dict[str, Path], TraceContents]:
    """Parquet tables: the CSV tables, converted by pyarrow's C++ reader (types inferred
    over the whole column, empty cells as nulls)."""
    import pyarrow.csv as pa_csv
    import pyarrow.parquet as pq

    staging = out / ".csv-staging"
    try:
        csvs, contents = export_csv(trace, staging)
        paths = {}
        for name, path in csvs.items():
            table = pa_csv.read_csv(
                path,
                read_options=pa_csv.ReadOptions(block_size=1 << 30),
                convert_options=pa_csv.ConvertOptions(strings_can_be_null=True),
            )
            paths[name] = out / f"{name}.parquet"
            pq.write_table(table, paths[name], compression="zstd")
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return paths, contents
