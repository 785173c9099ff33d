"""Test-wide settings.  Under CI (CI=true) Hypothesis runs derandomized, so a
submission's verdict does not depend on the draw; locally it explores afresh
each run, and a failure prints the example that replays it."""

import os

from hypothesis import settings

settings.register_profile("ci", derandomize=True, print_blob=True)
settings.register_profile("dev", print_blob=True)
settings.load_profile("ci" if os.environ.get("CI") == "true" else "dev")
