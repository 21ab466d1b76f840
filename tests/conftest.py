"""Hypothesis profiles for the whole suite.

`default` (CI and `bash scripts/test.sh`): derandomized, so the same commit gives the
same examples on every machine and a red run can be reproduced; a property that fails
only for some unlucky random draw is found with `explore`:
    HYPOTHESIS_PROFILE=explore .venv/bin/pytest tests/...
(random draws; each test keeps its own max_examples).
"""

import os

from hypothesis import settings

settings.register_profile("default", derandomize=True, deadline=None)
settings.register_profile("explore", derandomize=False, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
