"""``python -m bayes_bw.cli``: the same as the ``bayes-bw`` command."""

import sys

from . import main

sys.exit(main())
