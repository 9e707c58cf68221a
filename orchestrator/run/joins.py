"""An external participant that joins another run's keys is named at once (docs/WIRE.md §4.5).

A participant of `cosim run --external` given a wrong run id says everything on keys this run
never hears: the orchestrator would only say, at `simulation.join_timeout`, that it never showed.
The router's access rules let each user declare its liveliness token under its own name in any
run id but deliver only this run's to the others (`orchestrator.bus.access.access_control`), so
the router's own session, in the launcher, alone sees a token of this router's user under another
run id. It then says so on ``cosim/<run>/events/router``, a key no user may put on, and the
orchestrator ends the run at startup with that line.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from orchestrator.bus.codec import encode
from orchestrator.bus.topics import ALIVE_ROOT, Topics

ROUTER = "router"  # the name the router's own events go under
WRONG_RUN = "wrong_run"  # their kind
SAY_EVERY_S = 0.5
SAY_TIMES = 240  # 2 minutes: the orchestrator starts within that, or the run is over


def wrong_run_line(name: str, theirs: str, ours: str) -> str:
    return (f"{name} joined run {theirs}, not run {ours}: its run id is wrong (the join line "
            f"names run {ours}; docs/WIRE.md §7)")


class WrongRunWatch:
    """Watches the router's tokens for ``names`` under another run id than ``run_id``."""

    def __init__(self, router: Any, run_id: str, names: set[str]) -> None:
        self.router, self.run_id, self.names = router, run_id, set(names)
        self.topics = Topics(run_id)
        self.said: set[str] = set()
        self._subscriber = router.liveliness().declare_subscriber(f"{ALIVE_ROOT}/**", self._on_token)

    def _on_token(self, sample: Any) -> None:
        parts = str(sample.key_expr).split("/")  # cosim-alive/<run>/<name>/<nonce>
        if len(parts) != 4 or parts[1] == self.run_id or parts[2] not in self.names:
            return
        if parts[2] in self.said:
            return
        self.said.add(parts[2])
        line = wrong_run_line(parts[2], parts[1], self.run_id)
        # never block in a callback: the put goes from a thread of its own
        threading.Thread(target=self._say, args=(line,), daemon=True).start()

    def _say(self, line: str) -> None:
        """Said again every SAY_EVERY_S: the token may come before the orchestrator listens."""
        for time_said in range(SAY_TIMES):  # the console shows the first (an error), not the rest
            level = "info" if time_said else "error"
            event = encode({"level": level, "source": ROUTER, "kind": WRONG_RUN, "message": line})
            try:
                self.router.put(self.topics.events(ROUTER), event)
            except Exception:  # noqa: BLE001 - the router closed: the run is over
                return
            time.sleep(SAY_EVERY_S)

    def close(self) -> None:
        self._subscriber.undeclare()
