"""``python -m ap_agent``: the same as the ``rssi-agent`` command."""

import sys

from ap_agent.cli import main

sys.exit(main())
