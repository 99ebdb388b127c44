"""`python -m hybrid ...`: the same command line as `mapf-hybrid ...`."""

from hybrid.cli import main

raise SystemExit(main())
