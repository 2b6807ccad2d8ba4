"""``python -m services.perception``: run the perception service (see ``--help``)."""

import sys

from .service import PerceptionService

sys.exit(PerceptionService.main())
