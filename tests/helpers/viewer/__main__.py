import sys

from tests.helpers.viewer import main

raise SystemExit(main(sys.argv[1:]))
