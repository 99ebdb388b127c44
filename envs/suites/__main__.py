"""`python -m envs.suites`: rebuild or list the evaluation suites (see `envs.suites.main`)."""

import sys

from envs.suites import main

sys.exit(main())
