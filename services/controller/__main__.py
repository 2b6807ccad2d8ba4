"""``python -m services.controller``: run the controller service (same as ``hcbf controller``)."""

import sys

from services.controller.service import ControllerService

sys.exit(ControllerService.main())
