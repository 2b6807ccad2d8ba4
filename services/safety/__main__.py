"""``python -m services.safety``: run the safety service."""

import sys

from services.safety.service import SafetyService

sys.exit(SafetyService.main())
