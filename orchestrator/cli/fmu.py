"""Command-line entries for FMUs: `cosim fmu info`, what a user needs to write a plant's map."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def cmd_fmu_info(args: argparse.Namespace) -> int:
    from plant_fmu.ssp.description import is_system  # loads fmpy: only for this command

    if is_system(args.fmu):  # an SSP system of several FMUs
        from plant_fmu.ssp.info import describe_system, format_system_info

        info = describe_system(args.fmu)
        print(json.dumps(info, indent=2) if args.json else format_system_info(info))
        return 0
    from plant_fmu.info import describe_fmu, format_info

    info = describe_fmu(args.fmu)  # a bad file is one FMUError line, exit 2
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def add_commands(sub: Any) -> None:
    p = sub.add_parser("fmu", help="look into an FMU before using it as a plant")
    fmu_sub = p.add_subparsers(dest="fmu_command", required=True, help="what to do")
    info = fmu_sub.add_parser("info", help="FMI version, interfaces, every variable (causality, "
                              "type, shape, unit, start, min/max) and a proposed map")
    info.add_argument("fmu", type=Path, help="an .fmu file, or an SSP system (.ssp or .ssd)")
    info.add_argument("--json", action="store_true", help="one JSON document")
    info.set_defaults(func=cmd_fmu_info)
