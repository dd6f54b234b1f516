"""``python -m zerograsp_env.evaluate``: the closed-loop evaluation (``zerograsp-evaluate``), kept
at its documented path.

The code lives in :mod:`zerograsp_env.evaluation.evaluate` (the evaluation layer); this module
only forwards to it.
"""

import sys

from zerograsp_env.evaluation.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
