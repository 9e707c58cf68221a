"""Fixtures every kind of test shares; the markers are registered in pyproject.toml.

Tests under tests/unit/ are marked `unit`, those under tests/system/ `system`
(processes and the bus); `soak` tests run only with ``make soak``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers.cosim import make_trace

REPO = Path(__file__).resolve().parents[1]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        kind = "unit" if "/tests/unit/" in str(item.path) else "system"
        item.add_marker(getattr(pytest.mark, kind))
    if config.getoption("-m"):
        return
    skip = pytest.mark.skip(reason="soak test: run with make soak")
    for item in items:
        if "soak" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def fmus() -> Path:
    from plant_fmu.build import build_all

    build_all()
    return REPO / "build" / "fmus"


@pytest.fixture(scope="session")
def reference(tmp_path_factory: pytest.TempPathFactory, fmus: Path) -> Path:
    """A 1 s `cosim reference` trace of `default`, made once for the whole session."""
    return make_trace(tmp_path_factory.mktemp("ref"), "reference", "--duration", "1")


@pytest.fixture(scope="session")
def distributed(tmp_path_factory: pytest.TempPathFactory, fmus: Path) -> Path:
    """A 1 s `cosim run --loss 0.2` trace of `default`, made once for the whole session."""
    return make_trace(tmp_path_factory.mktemp("dist"), "run", "--duration", "1", "--loss", "0.2")
