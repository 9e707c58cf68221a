"""Write orchestrator/trace/foxglove_schemas.json: Foxglove's published JSON Schemas of the
well-known messages the trace's viewer channels carry, taken from the `@foxglove/schemas`
npm package that `make test` installs in build/foxglove-schemas (no Python package ships
them: foxglove-sdk bundles only their Protobuf descriptors). `cosim run` writes them into
every trace without npm; tests/system/test_foxglove.py checks the copy equals the package's.

    .venv/bin/python scripts/foxglove_schemas.py
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from orchestrator.trace.viewer import FOXGLOVE_SCHEMAS  # noqa: E402

PACKAGE_DIR = REPO / "build" / "foxglove-schemas"
OUT = REPO / "orchestrator" / "trace" / "foxglove_schemas.json"
DUMP = ("const p = require('@foxglove/schemas/package.json');"
        "console.log(JSON.stringify({version: p.version, schemas: require('@foxglove/schemas/jsonschema')}))")


def published() -> tuple[str, dict[str, dict]]:
    """(package version, name -> schema) of every JSON Schema the installed package exports."""
    node = shutil.which("node")
    if node is None or not (PACKAGE_DIR / "node_modules" / "@foxglove" / "schemas").is_dir():
        raise SystemExit("scripts/foxglove_schemas.py: @foxglove/schemas is not installed: run "
                         "make build/foxglove-schemas/node_modules/@foxglove/schemas")
    dump = json.loads(subprocess.run([node, "-e", DUMP], cwd=PACKAGE_DIR, capture_output=True,
                                     text=True, check=True).stdout)
    return dump["version"], {schema["title"]: schema for schema in dump["schemas"].values()}


def bundle() -> dict:
    version, schemas = published()
    names = sorted(set(FOXGLOVE_SCHEMAS.values()))
    return {"package": f"@foxglove/schemas@{version}", "schemas": {name: schemas[name] for name in names}}


def main() -> int:
    written = bundle()
    OUT.write_text(json.dumps(written, indent=1, sort_keys=True) + "\n")
    print(f"{OUT.relative_to(REPO)}: {written['package']}: {', '.join(written['schemas'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
