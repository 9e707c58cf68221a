"""`python -m orchestrator.cli`: how `cosim run` starts its children."""

import sys

from orchestrator.cli.main import main

sys.exit(main())
