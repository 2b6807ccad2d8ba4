"""``python -m services.robot_bridge``: run the robot bridge (same as ``hcbf robot_bridge``)."""

import sys

from services.robot_bridge.service import RobotBridgeService

sys.exit(RobotBridgeService.main())
