"""The agent tests' helpers live in ``agent_support.py`` beside this file.

pytest runs with ``--import-mode=importlib`` (pyproject), which puts no test directory on
``sys.path``; this directory is added here so the test modules can import the helpers.
"""

import sys
from pathlib import Path

_HERE = str(Path(__file__).parent)
if _HERE not in sys.path:
    sys.path.insert(0, _HERE)
