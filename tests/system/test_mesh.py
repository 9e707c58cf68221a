"""The peer mesh (`cosim run --mesh`): the processes linked to each other directly, step 0 only after
the step −1 handshake, the recording complete, and the trace still the reference's, bit for bit."""

from __future__ import annotations

from pathlib import Path

from orchestrator.bench.starts import one_start
from orchestrator.trace.reader import read_metadata
from tests.helpers.cosim import cosim, plant_states, summary

PROCESSES = 7  # the orchestrator, the leader and 5 agents of the default scenario: all peers


def test_mesh_starts_step_after_the_handshake_over_direct_links(tmp_path: Path, fmus: Path) -> None:
    for number in (1, 2, 3):
        out = tmp_path / f"start-{number}"
        start = one_start(number, out, duration=0.03, keep=True)
        assert start.ok, start
        assert start.steps == 30
        assert start.handshake_s is not None  # the orchestrator logged step −1 as done
        assert summary(out)["recording"]["complete"] is True
        links = {p["name"]: p.get("peer_links_at_step0")
                 for p in read_metadata(out / "trace.mcap")["participants"] if p["name"] != "recorder"}
        assert len(links) == PROCESSES
        # at step 0 the orchestrator, whose sources are everyone, was linked directly to every
        # other process (the router in the launcher, where the recorder lives, is no peer), and
        # everyone else to at least the orchestrator
        assert links["orchestrator"] == PROCESSES - 1, links
        assert min(links.values()) >= 1, links


def test_a_lossless_mesh_run_equals_the_reference_bit_for_bit(tmp_path: Path, fmus: Path) -> None:
    extra = ["--duration", "0.5", "--seed", "3"]
    cosim("reference", "default", *extra, "--out", str(tmp_path / "ref"))
    cosim("run", "default", *extra, "--mesh", "--out", str(tmp_path / "run"))
    reference = plant_states(tmp_path / "ref" / "trace.mcap")
    assert len(reference) == 5 * 500
    assert plant_states(tmp_path / "run" / "trace.mcap") == reference
    assert summary(tmp_path / "run")["recording"]["complete"] is True


def test_mesh_off_loopback_is_refused_in_one_line() -> None:
    done = cosim("agent", "default", "--id", "1", "--mesh", "--insecure",
                 "--endpoint", "tcp/192.0.2.1:7447", check=False, timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "--mesh" in lines[0] and "loopback" in lines[0], done.stderr
