"""The real app, but starting a viewer takes seconds, as on a busy booth machine's first page load.

Run as ``python -m helpers.slow_viewer_app <glados-app arguments>``.
"""

import sys
import time

from app import viewer

VIEWER_START_DELAY_S = 8.0
_get = viewer.ViewerPool.get


def _slow_get(self, key):
    if key not in self._viewers:
        time.sleep(VIEWER_START_DELAY_S)
    return _get(self, key)


viewer.ViewerPool.get = _slow_get

if __name__ == "__main__":
    from app.main import main

    sys.exit(main())
