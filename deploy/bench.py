"""`python -m deploy.bench`: the benchmarks, deploy/experiments/bench.py under the name the docs use."""

from __future__ import annotations

import sys

from deploy.experiments.bench import main

if __name__ == "__main__":
    sys.exit(main())
