"""``python -m hinf_opt.cli ARGS`` = ``hinf-opt ARGS``."""

import sys

from . import main

sys.exit(main())
