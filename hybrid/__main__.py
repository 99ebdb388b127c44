"""`python -m hybrid ...`: the same command line as `mapf-hybrid ...`."""

from hybrid.eval.cli import main

raise SystemExit(main())
