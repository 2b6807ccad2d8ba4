"""``python -m services.monitor``: run the monitor service (same as ``hcbf monitor``)."""

import sys

from services.monitor.service import MonitorService

sys.exit(MonitorService.main())
