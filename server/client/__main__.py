"""``python -m server.client``: the ``sherctl`` command line."""

import sys

from server.client.cli import main

if __name__ == "__main__":
    sys.exit(main())
