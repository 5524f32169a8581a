"""``python -m hinf_opt.bench ARGS`` = ``hinf-opt bench ARGS`` (same errors and exit codes)."""

import sys

from ..cli import main

sys.exit(main(["bench", *sys.argv[1:]]))
