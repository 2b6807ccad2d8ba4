"""Fakes of the FR3's vendor APIs that replace only what needs a robot.

``fci``          the robot side of the Franka Control Interface at 1 kHz: the checks libfranka's
                 firmware applies to a joint-velocity motion (discontinuities, limits, lost
                 cycles) and the arm that follows an accepted command.
``pylibfranka``  ``Robot`` / ``ActiveControlBase`` with readOnce/writeOnce on a fake FCI.
``franky``       ``Robot`` with asynchronous ``JointVelocityMotion`` tracked by franky's own
                 1 kHz Ruckig loop on a fake FCI.

Each fake module exposes the vendor's names (``Robot``, ``JointVelocities``,
``JointVelocityMotion``, ``Duration``, ``ControlException``, ``NetworkException`` ...); where the
real package is installed its classes other than the connection are the real ones.
"""
