"""`cosim export`: a trace as one table per message kind (CSV, or Parquet via pyarrow).

Each table has `t` first, then `node` where the topic names one, then one
column per field: arrays as W_1..W_n, link decisions as link_<from>_fate /
link_<from>_age (empty while the receiver holds no value from that source), and a
process's publish counts as one JSON cell (topic -> messages). Rows are
streamed to disk as they are read; a column first seen late (another node's
in-neighbour) is added at the end and earlier rows are padded with empty cells
when the file is closed.
"""

from __future__ import annotations

import csv
import json
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import IO, Any, Generic, TypeVar

from orchestrator.bus.codec import counts_of, decode
from orchestrator.bus.topics import is_viewer_topic, parse_topic, topic_kind
from orchestrator.outputs import make_own_folder, open_output
from orchestrator.trace.reader import TraceContents, iter_records

TABLE_NAMES = {"event": "events", "count": "counts"}


def flatten(message: dict[str, Any]) -> Iterator[tuple[str, Any]]:
    """(column, scalar) pairs of one message, in field order."""
    for key, value in message.items():
        if key == "counts" and isinstance(value, list) and (totals := counts_of(message)) is not None:
            yield key, json.dumps(totals, sort_keys=True)  # one cell: topic -> messages published
        elif isinstance(value, list):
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
    ref = parse_topic(topic)
    return None if ref is None else ref.node


class _Plan:
    """How one topic's messages become a row, learnt from its first message.

    Valid while a message has the same keys, array lengths and link sources;
    otherwise the row is built field by field by `flatten`.
    """

    def __init__(self, message: dict[str, Any]) -> None:
        self.keys = tuple(message)
        self.scalars = [k for k, v in message.items() if not isinstance(v, list | dict)]
        self.lists = [(k, len(v)) for k, v in message.items()
                      if isinstance(v, list) and all(not isinstance(x, list | dict) for x in v)]
        self.links = [(k, tuple(d["from"] for d in v), tuple(x for x in v[0] if x != "from"))
                      for k, v in message.items() if isinstance(v, list) and v
                      and all(isinstance(d, dict) and "from" in d for d in v)]
        n_parts = len(self.scalars) + len(self.lists) + len(self.links)
        self.valid = n_parts == len(message) and all(
            tuple(d) == ("from", *subs) for _k, _f, subs in self.links for d in message[_k])
        self.names = list(self.scalars)
        for key, n in self.lists:
            self.names += [f"{key}_{i}" for i in range(1, n + 1)]
        for _key, sources, subs in self.links:
            self.names += [f"link_{s}_{sub}" for s in sources for sub in subs]
        self.get_scalars = itemgetter(*self.scalars) if len(self.scalars) > 1 else None
        self.get_subs = [itemgetter(*subs) if len(subs) > 1 else None
                         for _k, _s, subs in self.links]
        self.order: Any = None  # itemgetter from plan values to table columns
        self.width = 0

    def values(self, message: dict[str, Any]) -> list[Any] | None:
        if tuple(message) != self.keys:
            return None
        if self.get_scalars is not None:
            values = list(self.get_scalars(message))
        else:
            values = [message[k] for k in self.scalars]
        for key, n in self.lists:
            items = message[key]
            if len(items) != n:
                return None
            values += items
        for (key, sources, subs), get in zip(self.links, self.get_subs, strict=True):
            decisions = message[key]
            if len(decisions) != len(sources):
                return None
            for decision, source in zip(decisions, sources, strict=True):
                if decision.get("from") != source or len(decision) != len(subs) + 1:
                    return None
                if get is None:
                    values.append(decision[subs[0]])
                else:
                    values += get(decision)
        return values


class KindTable:
    """The rows of one kind's table, built as `cosim export` builds them; where they go is the
    subclass's (a CSV file, or memory for the Python API: `orchestrator.api`)."""

    def __init__(self, with_node: bool) -> None:
        self.columns = ["t", "node"] if with_node else ["t"]
        self.index = {name: i for i, name in enumerate(self.columns)}
        self.rows = 0
        self._plans: dict[str, _Plan] = {}

    def _column(self, name: str) -> int:
        i = self.index.get(name)
        if i is None:
            i = self.index[name] = len(self.columns)
            self.columns.append(name)
        return i

    def add(self, topic: str, node: int | None, message: dict[str, Any]) -> None:
        plan = self._plans.get(topic)
        if plan is None:
            plan = self._plans[topic] = _Plan(message)
        values = plan.values(message) if plan.valid else None
        if values is None:
            # a message of another shape (a link's age appears once a value from it is held):
            # learn the plan anew from it, so that the messages after it take the fast path
            plan = self._plans[topic] = _Plan(message)
            values = plan.values(message) if plan.valid else None
        if values is None:
            row = self._generic_row(node, message)
        else:
            if plan.order is None or plan.width != len(self.columns):
                self._order(plan)
            values.append(node)
            values.append(None)
            row = plan.order(values)
        self._keep(row)
        self.rows += 1

    def _keep(self, row: Any) -> None:
        raise NotImplementedError

    def _order(self, plan: _Plan) -> None:
        """Map table columns to the plan's values (then node, then an empty cell)."""
        for name in plan.names:
            self._column(name)
        n = len(plan.names)
        source = {name: i for i, name in enumerate(plan.names)}
        source["node"] = n
        plan.order = itemgetter(*(source.get(c, n + 1) for c in self.columns))
        plan.width = len(self.columns)

    def _generic_row(self, node: int | None, message: dict[str, Any]) -> list[Any]:
        row: list[Any] = [None] * len(self.columns)
        if node is not None:
            row[1] = node
        for name, value in flatten(message):
            i = self._column(name)
            if i >= len(row):
                row.extend([None] * (i + 1 - len(row)))
            row[i] = value
        return row


class MemoryTable(KindTable):
    """A kind's table in memory: rows as lists, each as wide as the table once read."""

    def __init__(self, with_node: bool) -> None:
        super().__init__(with_node)
        self._rows: list[Any] = []

    def _keep(self, row: Any) -> None:
        self._rows.append(row)

    def records(self) -> list[list[Any]]:
        """Every row, padded with None to the table's final width (a column first seen late)."""
        width = len(self.columns)
        return [list(row) + [None] * (width - len(row)) for row in self._rows]


class CsvTable(KindTable):
    """One kind's CSV file; the header is written last, once every column is known."""

    def __init__(self, path: Path, with_node: bool) -> None:
        super().__init__(with_node)
        self.path = path
        self.body_path = path.with_name(f".{path.name}.body")
        self._body: IO[str] = open_output(self.body_path, "w")  # noqa: SIM115
        self._writer = csv.writer(self._body, lineterminator="\n")
        self.widths: list[tuple[int, int]] = []  # (rows, width) runs, widths only grow

    def _keep(self, row: Any) -> None:
        width = len(row)
        if self.widths and self.widths[-1][1] == width:
            self.widths[-1] = (self.widths[-1][0] + 1, width)
        else:
            self.widths.append((1, width))
        self._writer.writerow(row)

    def close(self) -> Path:
        self._body.close()
        final = len(self.columns)
        with open_output(self.path, "w") as out:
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


T = TypeVar("T", bound=KindTable)


class KindTables(Generic[T]):
    """Messages sorted into one table per kind (`TABLE_NAMES`), a node column where the topic
    names one; ``make(name, with_node)`` makes a kind's table when its first message comes."""

    def __init__(self, make: Callable[[str, bool], T]) -> None:
        self.make = make
        self.tables: dict[str, T] = {}
        self._by_topic: dict[str, tuple[T, int | None] | None] = {}

    def target(self, topic: str) -> tuple[T, int | None] | None:
        """The table (and node) of a topic's messages; None if it is in none."""
        target = self._by_topic.get(topic, False)
        if target is False:
            target = self._by_topic[topic] = self._table_for(topic)
        return target

    def add(self, topic: str, message: dict[str, Any]) -> bool:
        """One decoded message (a `run_reference` tap hands them over as made); False if its
        topic is in no table."""
        target = self.target(topic)
        if target is None:
            return False
        target[0].add(topic, target[1], message)
        return True

    def _table_for(self, topic: str) -> tuple[T, int | None] | None:
        kind = topic_kind(topic)
        if kind is None:
            return None
        name = TABLE_NAMES.get(kind, kind)
        node = node_of(topic)
        if name not in self.tables:
            self.tables[name] = self.make(name, node is not None)
        return self.tables[name], node


# why a message read from the trace is in no table, as `cosim export` says it
LEFT_OUT = {
    "viewer": "on the viewer's viz/* topics (drawn for Foxglove from the states and link "
              "fates, which are in the tables)",
    "foreign": "foreign (on the run's keys, not from the key's owner: see cosim inspect)",
    "other": "on topics that are not the run's",
    "unreadable": "that are not JSON objects",
}


@dataclass
class ExportResult:
    tables: dict[str, Path]
    messages: int  # messages read from the trace
    truncated: bool
    error: str | None
    damage: str | None  # what failed the reader's checks and was skipped, in one line
    rows: dict[str, int] = field(default_factory=dict)  # per table: one per message exported
    left_out: dict[str, int] = field(default_factory=dict)  # read, in no table: per LEFT_OUT reason

    def left_out_note(self) -> str:
        """What was read but is in no table, and why; '' if nothing."""
        return "; ".join(f"{n} messages {LEFT_OUT[why]}" for why, n in self.left_out.items() if n)


def export_csv(trace: Path, out: Path) -> ExportResult:
    """Write <kind>.csv files into `out`, streaming, in one pass over the trace."""
    make_own_folder(out)
    return _export_kinds(trace, out)


def _export_kinds(trace: Path, out: Path) -> ExportResult:
    tables = KindTables(lambda name, with_node: CsvTable(out / f"{name}.csv", with_node))
    try:
        contents, left_out = read_into(trace, tables)
    finally:
        paths = {name: table.close() for name, table in tables.tables.items()}
    return ExportResult(paths, contents.messages, contents.truncated, contents.error,
                        contents.damage_note(), {n: t.rows for n, t in tables.tables.items()}, left_out)


def read_into(trace: Path, tables: KindTables[Any]) -> tuple[TraceContents, dict[str, int]]:
    """Every message of a trace into ``tables``, in one pass; what the reader found, and how
    many messages were read but left out, per `LEFT_OUT` reason."""
    contents = TraceContents()
    left_out = dict.fromkeys(LEFT_OUT, 0)
    for topic, record in iter_records(trace, contents):
        target = tables.target(topic)
        if target is None:
            left_out["viewer" if is_viewer_topic(topic) else "other"] += 1
            continue
        message = decode(record.data)
        if message is not None:
            target[0].add(topic, target[1], message)
        else:
            left_out["unreadable"] += 1
    # read (and counted in contents.messages) but left out by iter_records
    left_out["foreign"] = contents.messages - sum(t.rows for t in tables.tables.values()) - sum(
        left_out.values())
    return contents, left_out


def export_parquet(trace: Path, out: Path) -> ExportResult:
    """Parquet tables: the CSV tables, converted by pyarrow's C++ reader (types inferred
    over the whole column, empty cells as nulls)."""
    import pyarrow.csv as pa_csv
    import pyarrow.parquet as pq

    staging = out / ".csv-staging"
    try:
        result = export_csv(trace, staging)
        paths = {}
        for name, path in result.tables.items():
            table = pa_csv.read_csv(
                path,
                read_options=pa_csv.ReadOptions(block_size=1 << 30),
                convert_options=pa_csv.ConvertOptions(strings_can_be_null=True),
            )
            paths[name] = out / f"{name}.parquet"
            pq.write_table(table, paths[name], compression="zstd")
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return ExportResult(paths, result.messages, result.truncated, result.error, result.damage,
                        result.rows, result.left_out)
