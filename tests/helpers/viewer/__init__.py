"""A real viewer for the tests: Foxglove Studio 1.48 (`@foxglove/studio-base`) in Chromium.

`Viewer` serves the host page (host.py), starts one browser (drive.cjs, through
playwright-core) for the whole session and opens traces or the live view in it.
`look` waits until what a person would see is there (or a failure bound passes)
and returns it: the problem list, the topics and each panel's text and
screenshot. The checks of a screenshot are here too: pixels of a colour.

    .venv/bin/python -m tests.helpers.viewer runs/x/trace.mcap [LAYOUT.json]

serves one trace and prints the URL to open in a browser (Ctrl-C ends it).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tests.helpers.viewer.host import MODULES, ViewerHost

HERE = Path(__file__).resolve().parent
CHROMIUM = Path("/usr/bin/chromium")
LOOK_BOUND_S = 480.0  # a failure bound: a page that shows nothing by then is reported, not waited on
POLL_S = 2.0


@dataclass
class Panel:
    id: str  # the layout's panel id, e.g. "3D!scene", "Plot!fig2q", "RosOut!log"
    text: str
    shot: Path
    size: tuple[float, float]
    legends: list[tuple[float, float, float, float]]  # boxes over the panel that are no curve


@dataclass
class View:
    problems: list[str] | None  # None: no problem list shown (no data source open)
    topics: list[str]
    panels: dict[str, Panel]
    errors: list[str]  # the page's console errors

    def panel(self, prefix: str) -> Panel:
        found = [p for p in self.panels.values() if p.id.startswith(prefix)]
        assert found, f"no {prefix} panel in the viewer (panels: {sorted(self.panels)})"
        return found[0]


def missing() -> str | None:
    """Why the viewer cannot run here, or None (make test installs all of it)."""
    if not CHROMIUM.exists():
        return f"{CHROMIUM} is missing: run `make viewer` (apt-get install chromium)"
    for package in ("@foxglove/studio-base", "react", "react-dom", "playwright-core"):
        if not (MODULES / package / "package.json").exists():
            return f"{package} is not in {MODULES}: run `make viewer`"
    if shutil.which("node") is None:
        return "node is not installed"
    return None


class Viewer:
    def __init__(self) -> None:
        self.host = ViewerHost()
        self.driver = subprocess.Popen(
            ["node", str(HERE / "drive.cjs"), str(MODULES), str(CHROMIUM)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ready = self._answer()
        self.version = ready.get("ready", "")

    def _answer(self) -> dict[str, Any]:
        assert self.driver.stdout is not None
        line = self.driver.stdout.readline()
        if not line:
            stderr = self.driver.stderr.read() if self.driver.stderr else ""
            raise AssertionError(f"the viewer's browser driver ended: {stderr[-3000:]}")
        return json.loads(line)

    def _call(self, **command: Any) -> dict[str, Any]:
        assert self.driver.stdin is not None
        self.driver.stdin.write(json.dumps(command) + "\n")
        self.driver.stdin.flush()
        answer = self._answer()
        if not answer.get("ok"):
            raise AssertionError(f"the viewer failed to {command['cmd']}: {answer.get('error')}")
        return answer

    def open(self, source: str | Path, layout: Path | None = None) -> str:
        """Open a trace file, or a live view by the ws:// URL `cosim run --live` printed."""
        url = self.host.url_of(str(source), layout)
        self._call(cmd="open", url=url)
        return url

    def play(self) -> None:
        """Play the trace, as a person watching it does (the Log panel shows only the last line
        at the playhead until it plays)."""
        self._call(cmd="play")

    def observe(self, shots: Path, tag: str, shoot: tuple[str, ...] = ("",)) -> View:
        """What is shown; screenshots of the panels whose ids start with one of ``shoot`` (all by
        default; a screenshot of a page busy with a live run takes seconds: name the panels)."""
        shots.mkdir(parents=True, exist_ok=True)
        found = self._call(cmd="observe", dir=str(shots), tag=tag, shoot=list(shoot))
        panels = {p["id"]: Panel(p["id"], p["text"], Path(p["shot"]), tuple(p["size"]),
                                 [tuple(b) for b in p["legends"]]) for p in found["panels"]}
        return View(found["problems"], found["topics"], panels, found["errors"])

    def look(self, shots: Path, tag: str, until: Callable[[View], bool],
             bound_s: float = LOOK_BOUND_S, shoot: tuple[str, ...] = ("",)) -> View:
        """Observe until ``until`` holds of what is shown, or ``bound_s`` pass; the last view."""
        deadline = time.monotonic() + bound_s
        failed = 0
        while True:
            try:
                view = self.observe(shots, tag, shoot)
            except AssertionError:
                # the page was too busy to answer a click or to draw a frame for a screenshot
                # (once in CI, stop 38): look again, at least once past the bound
                failed += 1
                if time.monotonic() > deadline and failed > 1:
                    raise
                continue
            if until(view) or time.monotonic() > deadline:
                return view
            time.sleep(POLL_S)

    def close(self) -> None:
        try:
            self._call(cmd="quit")
        except (AssertionError, BrokenPipeError, ValueError):
            pass
        try:
            self.driver.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.driver.kill()
            self.driver.wait()
        self.host.close()


def hex_colour(text: str) -> tuple[int, int, int]:
    return tuple(int(text[i:i + 2], 16) for i in (1, 3, 5))  # type: ignore[return-value]


def colour_pixels(shot: Path, rgb: tuple[int, int, int], tolerance: int = 40,
                  leave_out: list[tuple[float, float, float, float]] | None = None) -> int:
    """Pixels of a screenshot within ``tolerance`` (per channel) of ``rgb``, outside the boxes
    ``leave_out`` (x, y, width, height in CSS pixels of the screenshot)."""
    import numpy as np
    from PIL import Image

    image = np.asarray(Image.open(shot).convert("RGB")).astype(np.int16)
    near = np.all(np.abs(image - np.array(rgb, dtype=np.int16)) <= tolerance, axis=2)
    for x, y, w, h in leave_out or []:
        near[max(0, int(y) - 2):int(y + h) + 2, max(0, int(x) - 2):int(x + w) + 2] = False
    return int(near.sum())


def main(argv: list[str]) -> int:
    if len(argv) not in (1, 2):
        print(__doc__.strip().splitlines()[-3].strip(), file=sys.stderr)
        return 2
    host = ViewerHost()
    print(host.url_of(argv[0], Path(argv[1]) if len(argv) == 2 else None), flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        host.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
