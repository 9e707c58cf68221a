"""A recorder whose run never starts gives up after the start-up timeout instead of waiting for ever."""

from __future__ import annotations

import pytest

import orchestrator.bus.participant as participant
from orchestrator.bus.session import free_loopback_port, open_router
from orchestrator.errors import TRACE_FILE
from orchestrator.run.recorder import RecorderThread
from orchestrator.scenario import load

pytestmark = pytest.mark.system


def test_recorder_without_an_orchestrator_finishes(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(participant, "STARTUP_TIMEOUT_S", 1.0)
    router = open_router(f"tcp/127.0.0.1:{free_loopback_port()}")
    try:
        recorder = RecorderThread(load("default", duration=0.01), "alone", tmp_path, router)
        recorder._thread.join(30.0)
        assert not recorder.running(), "the recorder still waits for an orchestrator that never came"
        assert recorder.code == 3  # "the orchestrator vanished before the end of the run"
        assert (tmp_path / TRACE_FILE).stat().st_size > 0
    finally:
        router.close()
