"""`cosim sweep` end to end: engines, modes, resume, divergence, bad input, figures.

The points are short (0.2 to 0.6 s simulated): what is checked is that the
same sweep gives the same table however it runs, not what the study found.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from orchestrator.bus.session import free_loopback_port
from orchestrator.cli.main import main
from orchestrator.trace.metrics import trace_metrics
from tests.helpers.cosim import REPO, cosim

# one lossy, one bursty and one delayed (with jitter) point, as keys varied together
LINK_CASES = ("links.default.model+links.default.p+links.default.p_good_bad+links.default.p_bad_good"
              "+links.default.delay+links.default.jitter="
              "bernoulli+0.3+0+1+0+0,gilbert_elliott+0+0.1+0.3+0+0,bernoulli+0.1+0+1+3+2")


def table(folder: Path):  # noqa: ANN201 - a pyarrow Table
    return pq.read_table(folder / "results.parquet")


def test_local_pool_and_dask_cluster_give_the_same_table(tmp_path: Path, fmus: Path) -> None:
    from distributed import LocalCluster

    sweep = ["sweep", "default", "--vary", "links.default.p=0.2,0.6", "--vary", "links.default.delay=0,2",
             "--duration", "0.2"]
    cosim(*sweep, "--jobs", "2", "--out", str(tmp_path / "local"))
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp", host="127.0.0.1",
                      dashboard_address=":0") as cluster:
        cosim(*sweep, "--scheduler", cluster.scheduler_address, "--out", str(tmp_path / "dask"))
    local, dask = table(tmp_path / "local"), table(tmp_path / "dask")
    assert local.num_rows == 4
    assert local.equals(dask)
    assert local.column("outcome").to_pylist() == ["ok"] * 4
    # a loss of 0.6 drops more than one of 0.2: the values reached the points
    rates = dict(zip(local.column("links.default.p").to_pylist(), local.column("drop_rate").to_pylist(),
                     strict=True))
    assert rates[0.6] > rates[0.2] > 0
    assert (tmp_path / "local" / "results.csv").read_text().splitlines()[0].startswith(
        '"links.default.p","links.default.delay","seed","outcome"')
    assert not (tmp_path / "local" / "traces").exists()  # no --keep-traces
    figure = cosim("plot-sweep", str(tmp_path / "local")).stdout.strip()
    assert Path(figure).stat().st_size > 10_000  # the heat map of two keys


def test_reference_and_distributed_points_agree_bit_for_bit(tmp_path: Path, fmus: Path) -> None:
    sweep = ["sweep", "default", "--vary", LINK_CASES, "--duration", "0.6", "--jobs", "1"]
    cosim(*sweep, "--out", str(tmp_path / "ref"))
    cosim(*sweep, "--mode", "distributed", "--out", str(tmp_path / "dist"), timeout=600)
    ref, dist = table(tmp_path / "ref"), table(tmp_path / "dist")
    assert ref.column("outcome").to_pylist() == ["ok"] * 3
    assert ref.equals(dist)
    links = [json.loads(text) for text in ref.column("links").to_pylist()]
    assert links[0]["0->3"]["dropped"] > 0  # lossy
    assert links[1]["0->3"]["longest_drop_burst"] > 1  # bursty
    assert links[2]["0->3"]["mean_age_steps"] >= 3  # delayed


def test_kept_traces_give_the_metrics_the_sweep_computed_in_memory(tmp_path: Path, fmus: Path) -> None:
    cosim("sweep", "default", "--vary", "links.default.p=0.4", "--set", "links.default.delay=1",
          "--duration", "0.3", "--jobs", "1", "--keep-traces", "--out", str(tmp_path))
    record = json.loads((tmp_path / "points.jsonl").read_text())
    metrics, _ = trace_metrics(tmp_path / "traces" / "point-00000" / "trace.mcap")
    assert record["metrics"] == json.loads(json.dumps(metrics))


def test_a_diverging_point_is_a_row_not_a_crash(tmp_path: Path, fmus: Path) -> None:
    # deliberately unstable at c = 1e6: past the sampling check (docs/PROTOCOL.md §7)
    done = cosim("sweep", "default", "--vary", "control.c=100,1e6", "--duration", "0.3", "--jobs", "1",
                 "--set", "simulation.sampling_check=off", "--out", str(tmp_path))
    rows = table(tmp_path).to_pylist()
    assert rows[0]["outcome"] == "ok"
    assert rows[1]["outcome"].startswith("diverged at step ")
    assert rows[1]["diverged_step"] == int(rows[1]["outcome"].split(" ")[3]) < 300
    assert "1 diverged, 1 ok" in done.stdout
    # 0.3 s points against the 5 s window: said before the sweep starts, and in every row
    assert ("warning: 2 of 2 points last 0.3 s, not longer than the 5 s metrics window"
            in done.stderr)
    assert [row["steady_state"] for row in rows] == [False, False]
    figure = cosim("plot-sweep", str(tmp_path)).stdout.strip()
    assert Path(figure).stat().st_size > 10_000


def test_interrupted_sweep_resumes_where_it_stopped(tmp_path: Path, fmus: Path) -> None:
    argv = [sys.executable, "-m", "orchestrator.cli", "sweep", "default", "--vary",
            "links.default.p=0:0.3:0.1", "--duration", "4", "--jobs", "1", "--out", str(tmp_path)]
    # points of 4 simulated seconds (about a second of CPU each), so the Ctrl-C below lands
    # while points remain: with 0.2 s points all four could finish before it was sent
    proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    journal = tmp_path / "points.jsonl"
    deadline = time.monotonic() + 300
    while not (journal.exists() and journal.read_text().count("\n") >= 1) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)  # Ctrl-C
    _out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "the same command resumes it" in err
    finished = table(tmp_path).num_rows
    assert 1 <= finished < 4
    again = cosim(*argv[3:])
    assert f"{4 - finished} run now" in again.stdout
    assert table(tmp_path).num_rows == 4
    # a different sweep in the same folder is refused, and the table is left as it was
    assert main(["sweep", "default", "--vary", "links.default.p=0.5", "--duration", "0.2",
                 "--out", str(tmp_path)]) == 2
    assert table(tmp_path).num_rows == 4


@pytest.mark.parametrize("vary, says", [
    ("links.default.q=0,1", "links.default.q: unknown key"),
    ("links.default.p=0:0.5:0", "the step is zero"),
    ("links.default.p=0.5:0:0.1", "wrong sign"),
    ("links.default.p=0.5,1.5", "outside [0, 1]"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, fmus: Path, capsys: pytest.CaptureFixture[str],
                                          vary: str, says: str) -> None:
    assert main(["sweep", "default", "--vary", vary, "--duration", "0.2", "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err
    assert says in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "s").exists()  # nothing started


def test_unreachable_scheduler_is_one_line_and_exit_2(tmp_path: Path, fmus: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    address = f"tcp://127.0.0.1:{free_loopback_port()}"
    assert main(["sweep", "default", "--vary", "links.default.p=0.1", "--duration", "0.2",
                 "--scheduler", address, "--out", str(tmp_path / "s")]) == 2
    err = capsys.readouterr().err.strip()
    assert f"--scheduler {address}: cannot reach the scheduler" in err and len(err.splitlines()) == 1
