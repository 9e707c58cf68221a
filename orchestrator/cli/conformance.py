"""`cosim conformance ROLE -- COMMAND...`: check a participant a user brings (docs/WIRE.md §7).

It starts `cosim run SCENARIO --external ROLE` (short, lossless, then lossy), starts COMMAND with
the join line's endpoint, run id and password file (or waits for the participant to join by hand),
and checks what the project's own conformance participants are tested for: it joins and keeps the
contract to the end of the run, its counts reach the recorder, the process table marks it
external, and the trace equals `cosim reference` bit for bit. One line per check, PASS or FAIL;
exit 0 when every check passed, 1 otherwise, 2 on bad input.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

from orchestrator.bus.schemas import WIRE_SCHEMAS
from orchestrator.errors import UsageError

ROLE = re.compile(r"leader|agent-[1-9][0-9]*")
PARTICIPANT_GRACE_S = 10.0  # after the run's end, how long the participant has to end by itself
PLACEHOLDERS = ("endpoint", "run_id", "password_file", "user", "schemas")


def _cosim(*args: str) -> list[str]:
    return [sys.executable, "-m", "orchestrator.cli", *args]


def _join(line: str) -> dict[str, str]:
    """endpoint, run id and password file of `cosim run --external`'s line (launcher.invite)."""
    words = line.split()
    return {"endpoint": words[words.index("at") + 1], "run_id": words[words.index("run") + 1],
            "password_file": words[words.index("password") + 2]}


def _participant(command: list[str], join: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    """COMMAND with {endpoint}, {run_id}, {password_file}, {user} and {schemas} filled in, the
    same in COSIM_ENDPOINT, COSIM_RUN_ID, ... of its environment."""
    argv = [re.sub(r"\{(" + "|".join(PLACEHOLDERS) + r")\}", lambda m: join[m[1]], word)
            for word in command]
    env = {**os.environ, **{f"COSIM_{name.upper()}": value for name, value in join.items()}}
    with log.open("wb") as out:
        return subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env)


def _lines_of(stream: Any, into: list[str]) -> threading.Thread:
    """The run's remaining output, read (an undrained pipe would stall it) and echoed."""
    def read() -> None:
        for line in stream:
            into.append(line)
            print(f"  {line}", end="", file=sys.stderr, flush=True)

    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    return thread


def _wait(proc: subprocess.Popen[str], seconds: float) -> int | None:
    try:
        return proc.wait(timeout=seconds)
    except subprocess.TimeoutExpired:
        return None


def check_case(args: argparse.Namespace, name: str, options: list[str]) -> list[tuple[bool, str]]:
    """One run with the participant external, and its checks: (passed, what) per check."""
    from orchestrator.trace.diff import diff_traces, format_diff
    from orchestrator.trace.reader import read_metadata

    folder = args.out / name
    scenario = [args.scenario, "--duration", str(args.duration), *options,
                *(word for text in args.set for word in ("--set", text))]
    force = ["--force"] if args.force else []
    run = subprocess.Popen(_cosim("run", *scenario, "--external", args.role, "--out",
                                  str(folder / "run"), *force), stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
    assert run.stderr is not None
    said: list[str] = []
    line = ""
    while not line.startswith(f"external {args.role}: join run "):  # said before any step
        line = run.stderr.readline()
        if not line:
            code = run.wait()
            if code == 2:  # the run refused the scenario or the role: the user's input
                raise UsageError(_refusal("".join(said).strip().splitlines()[-1]))
            return [(False, f"{name}: the run ended before it said how to join (exit {code}): "
                     f"{''.join(said).strip()}")]
        said.append(line)
    join = {**_join(line), "user": args.role, "schemas": str(WIRE_SCHEMAS)}
    print(f"{name}: {line}", end="", file=sys.stderr, flush=True)
    reader = _lines_of(run.stderr, said)
    participant = None
    if args.participant:
        participant = _participant(args.participant, join, folder / "participant.log")
    quit_early = None  # the participant's exit code, if it failed while the run waited for it
    try:
        while (code := _wait(run, 0.2)) is None:
            if participant is not None and participant.poll() not in (None, 0) and quit_early is None:
                quit_early = participant.returncode  # no use waiting out join_timeout: stop the run
                run.send_signal(signal.SIGINT)
        reader.join()
        ended = None
        if participant is not None:
            try:
                ended = participant.wait(timeout=PARTICIPANT_GRACE_S)
            except subprocess.TimeoutExpired:
                participant.kill()
                participant.wait()
    finally:
        if run.poll() is None:
            run.kill()
        if participant is not None and participant.poll() is None:
            participant.kill()
    results: list[tuple[bool, str]] = []
    why = next((text.strip() for text in reversed(said) if "orchestrator exited" in text
                or text.startswith("cosim run:")), f"exit {code}")
    if quit_early is not None:
        why = f"the participant exited with code {quit_early} while the run waited for it"
    results.append((code == 0, f"{name}: {args.role} joined and kept the contract to the end "
                    f"of the run" + ("" if code == 0 else f": {why}")))
    if participant is not None:
        results.append((ended == 0, f"{name}: the participant ended by itself, exit 0"
                        + ("" if ended == 0 else f": {'still running' if ended is None else f'exit {ended}'}"
                           f" (its output: {folder / 'participant.log'})")))
    trace = folder / "run" / "trace.mcap"
    if code != 0 or not trace.is_file():
        return results
    metadata = read_metadata(trace)
    recording = metadata.get("recording") or {}
    results.append((recording.get("complete") is True, f"{name}: its counts reached the recorder "
                    "and agree with what was recorded"))
    rows = {row.get("name"): row for row in metadata.get("participants") or []}
    results.append((rows.get(args.role, {}).get("external") is True,
                    f"{name}: the trace's process table marks {args.role} external"))
    reference = subprocess.run(_cosim("reference", *scenario, "--out", str(folder / "reference"), *force),
                               capture_output=True, text=True, stdin=subprocess.DEVNULL)
    if reference.returncode != 0:
        results.append((False, f"{name}: cosim reference failed: {reference.stderr.strip()}"))
        return results
    difference = diff_traces(trace, folder / "reference" / "trace.mcap")
    shown = "" if difference.identical else ": " + format_diff(
        trace, folder / "reference" / "trace.mcap", difference).replace("\n", "; ")[:300]
    results.append((difference.identical, f"{name}: the trace equals cosim reference's bit for "
                    f"bit{shown}"))
    return results


def _refusal(line: str) -> str:
    """`cosim run`'s refusal in this command's words: a role it does not have is named as
    this command's ROLE (not as run's --external), among the roles this command checks."""
    line = line.removeprefix("cosim run: ")
    if not line.startswith("--external "):
        return line
    agents = re.search(r"agent-1\.\.agent-\d+", line)
    roles = "leader" + (f", {agents.group(0)}" if agents else "")
    return f"{line.removeprefix('--external ').split(';')[0]}; one of {roles}"


def cmd_conformance(args: argparse.Namespace) -> int:
    if not ROLE.fullmatch(args.role):
        raise UsageError(f"{args.role}: not a role (leader, or agent-<i>)")
    # argparse's remainder takes the options after ROLE too: they are those before "--" (a
    # "--" right after ROLE argparse drops itself)
    words = args.participant
    if words and not words[0].startswith("-"):
        options, command = [], words
    elif "--" in words:
        options, command = words[:words.index("--")], words[words.index("--") + 1:]
    else:
        options, command = words, []
    if options:
        args = args.parser.parse_args([*options, args.role])
    args.participant = command
    if args.participant and shutil.which(args.participant[0]) is None:
        raise UsageError(f"{args.participant[0]}: no such command")
    if not args.duration > 0 or not 0.0 <= args.loss <= 1.0:
        raise UsageError(f"--duration {args.duration:g} must be > 0 and --loss {args.loss:g} in [0, 1]")
    if not args.participant:
        print(f"cosim conformance: {args.role} joins by hand, once per run, from the line each "
              "run prints (docs/WIRE.md §7)", file=sys.stderr)
    cases = [("lossless", [])] + ([("lossy", ["--loss", f"{args.loss:g}"])] if args.loss > 0 else [])
    results = [result for name, options in cases for result in check_case(args, name, options)]
    for passed, what in results:
        print(f"{'PASS' if passed else 'FAIL'} {what}")
    failed = sum(not passed for passed, _ in results)
    print(f"{args.role}: {len(results) - failed} of {len(results)} checks passed"
          + ("" if not failed else "; docs/WIRE.md says what each one needs"))
    return 0 if not failed else 1


def add_commands(sub: Any) -> None:
    p = sub.add_parser("conformance", help="check a participant you bring against the wire "
                       "contract (docs/WIRE.md): runs with it external equal the reference")
    p.add_argument("role", help="the role it takes: leader, or agent-<i>")
    p.add_argument("participant", nargs=argparse.REMAINDER,
                   help="-- COMMAND...: how to start it; {endpoint}, {run_id}, {password_file}, "
                   "{user}, {schemas} are filled in (and COSIM_ENDPOINT, ... set); none: it joins "
                   "by hand from each run's line")
    p.add_argument("--scenario", default="default", help="the scenario (default: default)")
    p.add_argument("--duration", type=float, default=0.3, help="simulated seconds per run (0.3)")
    p.add_argument("--loss", type=float, default=0.2,
                   help="the lossy run's loss probability (0.2; 0: the lossless run only)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a scenario key for both runs and their references")
    p.add_argument("--out", type=Path, default=Path("runs/conformance"),
                   help="where the runs and their references go (runs/conformance)")
    p.add_argument("--force", action="store_true", help="overwrite the runs of an earlier check")
    p.set_defaults(func=cmd_conformance, parser=p)
