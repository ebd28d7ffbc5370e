"""Human-in-the-loop active-learning sessions (paper Sec. V-B, Algorithm 1 with a real teacher).

A session is a folder that a robot program, the ``bpromp-jax`` console script and a person can
take turns on (docs/session.md):

- :mod:`~bpromp_jax.session.settings`: ``session.json``, the settings and their checks;
- :mod:`~bpromp_jax.session.folder`: the demonstration files, their index, the lock and the
  damage scan;
- :mod:`~bpromp_jax.session.teaching`: :class:`TeachingSession`, the teaching logic on top.

Crash safety: every file is written by :mod:`bpromp_jax.io` (temporary file, fsync, atomic
rename), and the demonstration files are the truth.
"""

from bpromp_jax.predictive import Prediction
from bpromp_jax.session.folder import (
    DEMO_DIR,
    INDEX_FILE,
    Damaged,
    Demonstration,
    DemonstrationFolder,
)
from bpromp_jax.session.settings import (
    FORMAT,
    MAX_ABS_VALUE,
    MAX_GRID_POINTS,
    MAX_STEPS,
    SETTINGS_FILE,
    VERSION,
    check_grid_size,
    default_grid_size,
    estimator_defaults,
)
from bpromp_jax.session.teaching import (
    DUPLICATE_ATOL,
    DUPLICATE_RTOL,
    HISTORY_FILE,
    MODEL_FILE,
    Request,
    TeachingSession,
)

__all__ = [
    "DEMO_DIR",
    "DUPLICATE_ATOL",
    "DUPLICATE_RTOL",
    "FORMAT",
    "HISTORY_FILE",
    "INDEX_FILE",
    "MAX_ABS_VALUE",
    "MAX_GRID_POINTS",
    "MAX_STEPS",
    "MODEL_FILE",
    "SETTINGS_FILE",
    "VERSION",
    "Damaged",
    "Demonstration",
    "DemonstrationFolder",
    "Prediction",
    "Request",
    "TeachingSession",
    "check_grid_size",
    "default_grid_size",
    "estimator_defaults",
]
