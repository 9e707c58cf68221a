"""The `cosim` command line: argument parsing and printing only. Every bad input ends in one
line and exit code 2 (`orchestrator.errors`)."""

from orchestrator.cli.main import main

__all__ = ["main"]
