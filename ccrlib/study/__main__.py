"""``python -m ccrlib.study``: run the study's notebooks (see :mod:`ccrlib.study.runner`)."""

import sys

from .runner import main

sys.exit(main())
