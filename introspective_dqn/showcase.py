"""``python -m introspective_dqn.showcase``: the command line of
:mod:`introspective_dqn.analysis.showcase` (the paper's Fig. 1 in minutes)."""

import sys

from introspective_dqn.analysis.showcase import main

if __name__ == "__main__":
    sys.exit(main())
