"""A run's messages as pandas DataFrames, one per kind: the tables of `cosim export`.

`orchestrator.api` hands them out (``Run.tables``, ``load_trace``); pandas is the
`cosim[api]` extra, imported only when a table is asked for.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Any

from orchestrator.trace.export import KindTables, MemoryTable

if TYPE_CHECKING:
    import pandas as pd

PANDAS_MISSING = "the tables are pandas DataFrames: install pandas (pip install 'cosim[api]')"
_LINK_COLUMN = re.compile(r"link_(\d+)_(.+)")


def pandas() -> Any:
    """pandas, or one line saying how to install it (the `api` extra)."""
    try:
        import pandas as pd
    except ModuleNotFoundError:
        raise ModuleNotFoundError(PANDAS_MISSING) from None
    return pd


class Tables:
    """A run's messages as one table per kind, the tables of `cosim export`: ``names``, and
    each as a pandas DataFrame by `table` (or the shortcuts ``states``, ``controls``...),
    its rows by step and node (the events and counts as they came), its link columns by source."""

    def __init__(self, kinds: KindTables[MemoryTable]) -> None:
        self._kinds = kinds
        self._frames: dict[str, pd.DataFrame] = {}

    @property
    def names(self) -> list[str]:
        return sorted(self._kinds.tables)

    def table(self, name: str) -> pd.DataFrame:
        """One kind's table (plant_state, plant_truth, leader_state, agent_state,
        agent_control, clock, events, counts); an empty one if the run sent none."""
        frame = self._frames.get(name)
        if frame is None:
            pd = pandas()
            kind = self._kinds.tables.get(name)
            frame = (pd.DataFrame(kind.records(), columns=kind.columns) if kind is not None
                     else pd.DataFrame())
            # by step and node, and the link columns by source, not in the order a recorder
            # heard them: a distributed run's tables are then its reference's
            frame = frame[sorted(frame.columns, key=_column_order)]
            order = [c for c in ("step", "node") if c in frame.columns]
            if order and name not in ("events", "counts"):
                frame = frame.sort_values(order, kind="stable").reset_index(drop=True)
            self._frames[name] = frame
        return frame

    @property
    def states(self) -> pd.DataFrame:
        """The plants' measured states: t, node, step, q, qd."""
        return self.table("plant_state")

    @property
    def leader(self) -> pd.DataFrame:
        """The leader's state x_0: t, step, q, qd, u0, reference."""
        return self.table("leader_state")

    @property
    def controls(self) -> pd.DataFrame:
        """Each agent's control message: t, node, step, u, the protocol's signals, W_1..W_n, and
        link_<from>_fate / link_<from>_age of each of its in-links."""
        return self.table("agent_control")

    @property
    def link_fates(self) -> pd.DataFrame:
        """One row per link and step, from the controls: t, step, receiver, source, fate, and
        the link's other fields (age)."""
        pd = pandas()
        controls = self.controls
        by_source: dict[int, dict[str, str]] = {}
        for column in controls.columns:
            if (match := _LINK_COLUMN.fullmatch(str(column))) is not None:
                by_source.setdefault(int(match[1]), {})[column] = match[2]
        parts = []
        for source, columns in sorted(by_source.items()):
            part = controls[["t", "step", "node", *columns]].rename(columns={**columns, "node": "receiver"})
            part = part[part["fate"].notna()]
            part.insert(3, "source", source)
            parts.append(part)
        if not parts:
            return pd.DataFrame(columns=["t", "step", "receiver", "source", "fate"])
        fates = pd.concat(parts, ignore_index=True)
        return fates.sort_values(["step", "receiver", "source"], kind="stable").reset_index(drop=True)


def _column_order(column: str) -> tuple[int, int]:
    """The link columns (link_<from>_<field>) after the others, by source; the rest stay."""
    match = _LINK_COLUMN.fullmatch(column)
    return (1, int(match[1])) if match else (0, 0)


def memory_tables() -> KindTables[MemoryTable]:
    return KindTables(lambda _name, with_node: MemoryTable(with_node))
