"""Every kind of trace the project writes, and the live view, opened in a real Foxglove viewer.

The viewer is Foxglove Studio's open-source core (`@foxglove/studio-base` 1.48.0)
on the host page of tests/helpers/viewer, in Debian's Chromium (`make viewer`).
Each test opens a trace with its `cosim layout` and checks what a person sees:
no channel in the problem list, the arms drawn in the 3D panel (pixels of the
arms' colour), the followers' curves in the Plot panel (pixels of each
follower's series colour, the legend left out) and the run's start line in the
Log panel. The distributed run and the reference are opened with every panel of
their layouts (the layout `cosim layout` writes, and docs/foxglove-layout.json);
the other traces with the three panels checked, taken from their own `cosim
layout` (a page of ten panels takes twice as long to load on this machine).
One browser page serves the module: each trace is a new App in it, so the 56 MB
bundle is parsed once. Screenshots stay in tmp_path.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from orchestrator.bus.session import free_loopback_port
from orchestrator.trace.viewer import ARM_COLOUR
from tests.helpers.cosim import REPO, cosim, truncate
from tests.helpers.viewer import View, Viewer, colour_pixels, hex_colour, missing

pytestmark = pytest.mark.viewer  # make viewer-test (tests/conftest.py says why)

ARM_RGB = tuple(round(255 * c) for c in ARM_COLOUR[:3])
# Foxglove 1.48's plot palette (studio-base util/plotColors.js): series 2-6 of Fig 2a are q_1..q_5
FOLLOWER_COLOURS = {f"q_{i}": hex_colour(c) for i, c in
                    enumerate(("#f5774d", "#f7df71", "#5cd6a9", "#61cbff", "#a395e2"), 1)}
MIN_PIXELS = 30  # a curve or an arm, not a stray antialiased pixel


CHECKED_PANELS = ("3D!scene", "Plot!fig2q", "RosOut!log")


@pytest.fixture(scope="module")
def viewer() -> Iterator[Viewer]:
    why = missing()
    if why is not None:  # make test installs the viewer: a check never made must not pass
        pytest.fail(f"the viewer is not installed: {why}")
    opened = Viewer()
    yield opened
    opened.close()


def layout_for(trace: Path, out: Path, checked_only: bool = False) -> Path:
    """`cosim layout` of ``trace``; with ``checked_only``, just the panels the test checks."""
    cosim("layout", str(trace), "--out", str(out), "--force")
    return checked_panels(out, out) if checked_only else out


def checked_panels(layout: Path, out: Path) -> Path:
    """The 3D, Fig 2a and Log panels of ``layout``, side by side, the rest of it as it was."""
    data = json.loads(layout.read_text())
    data["configById"] = {panel: data["configById"][panel] for panel in CHECKED_PANELS}
    # the 3D panel a third of the width: software WebGL draws each of its pixels on the CPU
    data["layout"] = {"direction": "row", "first": CHECKED_PANELS[0], "splitPercentage": 33, "second": {
        "direction": "column", "first": CHECKED_PANELS[1], "second": CHECKED_PANELS[2]}}
    out.write_text(json.dumps(data))
    return out


def log_text(view: View) -> str:
    return view.panel("RosOut!").text if any(p.startswith("RosOut!") for p in view.panels) else ""


def curves_missing(view: View) -> list[str]:
    plot = view.panel("Plot!fig2q")
    return [name for name, rgb in FOLLOWER_COLOURS.items()
            if colour_pixels(plot.shot, rgb, 30, plot.legends) < MIN_PIXELS]


def arm_pixels(view: View) -> int:
    return colour_pixels(view.panel("3D!").shot, ARM_RGB, 25)  # type: ignore[arg-type]


def loaded(view: View) -> bool:
    """The data is in: the problem list is up, the log has lines and the plot its curves."""
    return (view.problems is not None and bool(view.topics)
            and "[" in log_text(view) and any(p.startswith("Plot!fig2q") for p in view.panels)
            and not curves_missing(view))


def check_panels(viewer: Viewer, source: str | Path, layout: Path, shots: Path, start_line: str,
                 live: bool = False) -> View:
    """Open ``source`` with ``layout``; assert what a person sees, naming the panel that fails."""
    viewer.open(source, layout)
    view = viewer.look(shots, "loading", loaded, shoot=("Plot!fig2q",))
    assert view.problems is not None, f"the viewer shows no data source for {source} ({shots})"
    assert view.problems == [], f"the viewer's problem list for {source}: {view.problems}"
    expected = set(json.loads(layout.read_text())["configById"])
    assert expected <= set(view.panels), f"panels of {layout.name} not shown: {expected - set(view.panels)}"
    assert not (missed := curves_missing(view)), (
        f"Plot panel Fig 2a ({view.panel('Plot!fig2q').shot}): no curve of {missed}")
    if not live:  # at the start a seek shows one message per topic: a person presses play
        viewer.play()

    def shown(v: View) -> bool:
        return start_line in log_text(v) and arm_pixels(v) >= MIN_PIXELS

    view = viewer.look(shots, "played", shown, bound_s=30, shoot=("RosOut!", "3D!"))
    plays = 1
    if arm_pixels(view) < MIN_PIXELS and not live:
        # Foxglove 1.48's 3D panel sometimes draws a trace's frames but none of its scene through
        # a first playback (7 of 35 opens here, docs/VIEWING.md); pressing Play again drew it
        # each of the 5 times it was tried
        viewer.play()
        plays = 2
        view = viewer.look(shots, "replayed", shown, bound_s=60, shoot=("RosOut!", "3D!"))
    assert start_line in log_text(view), (
        f"Log panel ({view.panel('RosOut!').shot}): no line '{start_line}'; it shows "
        f"{log_text(view)[:400]!r}")
    assert arm_pixels(view) >= MIN_PIXELS, (
        f"3D panel ({view.panel('3D!').shot}): {arm_pixels(view)} pixels of the arms' colour "
        f"{ARM_RGB} after {plays} playback(s): the arms are not drawn")
    return view


def start_of(mode: str, steps: int, step: str = "0.001") -> str:
    return f"start: run default ({mode}), {steps} steps of {step} s, 5 followers"


@pytest.fixture(scope="module")
def shipped_layout() -> Path:
    return REPO / "docs" / "foxglove-layout.json"


def test_a_distributed_run_in_the_viewer(viewer: Viewer, distributed: Path, tmp_path: Path) -> None:
    layout = layout_for(distributed, tmp_path / "layout.json")
    check_panels(viewer, distributed, layout, tmp_path, start_of("distributed", 1000))


def test_a_reference_with_the_shipped_layout(viewer: Viewer, reference: Path, tmp_path: Path,
                                            shipped_layout: Path) -> None:
    """docs/foxglove-layout.json: the layout of `default`, loaded by the viewer, every panel shown."""
    check_panels(viewer, reference, shipped_layout, tmp_path, start_of("reference", 1000))


def test_a_cut_and_a_repaired_trace(viewer: Viewer, distributed: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cosim("filter", str(distributed), "--to", "0.6", "--out", str(cut))
    check_panels(viewer, cut, layout_for(cut, tmp_path / "cut.json", checked_only=True),
                 tmp_path / "cut", start_of("distributed", 1000))
    repaired = tmp_path / "repaired.mcap"
    cosim("repair", str(truncate(distributed, tmp_path / "killed.mcap")), "--out", str(repaired))
    check_panels(viewer, repaired, layout_for(repaired, tmp_path / "repaired.json", checked_only=True),
                 tmp_path / "repaired", start_of("distributed", 1000))


def test_a_diverged_run_and_a_sweep_s_kept_trace(viewer: Viewer, tmp_path: Path, fmus: Path) -> None:
    diverged = tmp_path / "diverged"
    done = cosim("run", "default", "--duration", "1", "--set", "control.c=1e7", "--set",
                 "simulation.sampling_check=off", "--out", str(diverged), check=False)
    assert done.returncode != 0, "control.c=1e7 was meant to diverge"
    trace = diverged / "trace.mcap"
    check_panels(viewer, trace, layout_for(trace, tmp_path / "diverged.json", checked_only=True),
                 tmp_path / "d", start_of("distributed", 1000))
    cosim("sweep", "default", "--vary", "links.default.p=0.2", "--duration", "0.5", "--jobs", "1",
          "--keep-traces", "--out", str(tmp_path / "sweep"))
    kept = tmp_path / "sweep" / "traces" / "point-00000" / "trace.mcap"
    check_panels(viewer, kept, layout_for(kept, tmp_path / "sweep.json", checked_only=True),
                 tmp_path / "s", "start: run ")


def test_the_live_view_in_the_viewer(viewer: Viewer, tmp_path: Path, fmus: Path,
                                     shipped_layout: Path) -> None:
    """`cosim run --live --realtime`, opened by the URL the command prints, with the checked panels
    of the layout of `default`. The run is long enough to be watched and is ended by Ctrl-C once
    the panels showed it. Paced, as a person watching it runs it: a free-running run takes both
    cores from the browser, whose software WebGL then drew no frame for a screenshot in 120 s
    on CI's loaded machine (stop 38); at 5 ms the run takes about half of them."""
    layout = checked_panels(shipped_layout, tmp_path / "live.json")
    port = free_loopback_port()
    run = subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "run", "default", "--duration", "60", "--live",
         "--live-port", str(port), "--realtime", "--set", "simulation.step=0.005", "--set",
         "control.gains=sampled", "--out", str(tmp_path / "run")],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, stdin=subprocess.DEVNULL)
    try:
        assert run.stdout is not None
        url = None
        for line in run.stdout:  # the URL as the command prints it (a token may be in its query)
            if (found := re.search(r"(wss?://\S+)", line)) and "live view" in line:
                url = found.group(1)
                break
        assert url is not None, "cosim run --live printed no ws:// URL"
        check_panels(viewer, url, layout, tmp_path, start_of("distributed", 12000, "0.005"),
                     live=True)
    finally:
        if run.poll() is None:
            run.send_signal(signal.SIGINT)
        try:
            run.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            run.kill()
            run.communicate()
