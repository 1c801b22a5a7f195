"""``rssi-centre demo`` as a real process, for the tests of this directory.

pytest runs with ``--import-mode=importlib``, which puts no test directory on
``sys.path``; this directory is added here so the test modules can import
``demo_support``.
"""

from __future__ import annotations

import sys
from pathlib import Path

_HERE = str(Path(__file__).parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)
