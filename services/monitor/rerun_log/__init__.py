"""What the safety layer sees, as a rerun recording: one logger for the monitor and ``hcbf sim``.

:class:`CellLogger` turns the state of one robot cell into rerun entities. The monitor service
feeds it from the bus (through :class:`services.monitor.dispatch.WireLogger`), ``hcbf sim --rerun``
from the in-process loop (:mod:`hcbf.observe.sim`); both therefore write the same entity paths:

=====================================  ===================================================
entity                                 contents
=====================================  ===================================================
``world``                              3D scene, robot base frame, z up (static view coords)
``world/robot/urdf/...``               the FR3 from ``shared/robot/fr3.urdf`` (static; frames
                                       ``fr3_link0..7``, ``fr3_flange``)
``world/robot/base``                   attaches the URDF root frame to the scene (static)
``world/robot/joint_transforms``       ``Transform3D`` per revolute joint from the robot state
                                       (animates the URDF frames)
``world/robot/frames/<link>``          axes of each URDF link frame (static, moved by the above)
``world/robot/links``                  the arm as a line strip base -> joints -> flange
``world/robot/ee``                     end effector; ``world/robot/target``: controller's p_des
``world/robot/spheres``                barrier spheres, coloured by their smallest barrier
                                       value h: green >= ``h_safe``, yellow, red at h <= 0
``world/robot/capsules``, ``.../boxes``  barrier capsules and boxes (``fr3_hand``), same colours
``world/person/margins``               each body part inflated by the separation margin the
                                       filter used (``SafetyStatus.margins``), wireframe
``world/person/parts``                 body-part spheres, coloured by priority level
``world/person/velocity``              body-part velocity arrows (1 s of motion)
``world/person/keypoints``             raw skeleton keypoints; ``world/person/skeleton`` lines
``timeseries/qdot/joint<i>/perf|safe`` per joint: the controller's vs the filter's command
``timeseries/delta/level<k>``          relaxation used per priority level (safety status)
``timeseries/distance/<part>``         smallest surface distance robot <-> body part (m)
``timeseries/min_h/<part>``            the filter's own smallest h per part (safety status)
``timeseries/safety/status``           0 ok, 1 relaxed, 2 degraded, 3 infeasible, 4 stop, 5 hold
``timeseries/safety/solve_us``         filter time per cycle; ``.../iterations``: QP iterations
``timeseries/tracking_error_m``        |end effector - p_des|
``timeseries/latency_ms``              body-part stamp -> arrival of the first qdot_safe from it
``timeseries/rate_hz/<stream>``        messages per second per bus stream
``timeseries/bad_messages/<who>/<in>`` rejected payloads: ``monitor/<stream>`` (seen by the
                                       monitor), ``safety/<input>`` (reported by safety)
``timeseries/stale/<input>``           1 while safety reports that input stale
``timeseries/perception/fps``          perception frame rate (perception status)
``timeseries/monitor/dropped|queue``   the monitor's own backlog: dropped messages, queue depth
``log/safety``, ``log/perception``,    text events: status changes, stop reasons, robot mode,
``log/robot``, ``log/monitor``         stale perception, monitor drops
=====================================  ===================================================

Cost: a ``RecordingStream.log`` call costs ~0.2-0.5 ms of Python here (building the arrow
batches), so nothing per-sample goes through it: time series, joint transforms and the 3D
frames are buffered and sent as columns (``send_columns``, one call per entity per
:meth:`CellLogger.flush`, a few us per sample), and the 3D scene is decimated to ``scene_hz``
(robot and person each) on the data's own clock. Only rare text events are logged at once.
A viewer therefore sees the data in steps of the flush interval. Not thread-safe: one thread
logs (the monitor's worker).

One concept per module, the public names re-exported here:

* ``cell_logger``: :class:`CellLogger` and ``STATUS_CODES`` (the entities above);
* ``stream``: :func:`open_stream` (a recording stream and its sinks), :func:`default_blueprint`
  (the viewer layout), ``APPLICATION_ID``;
* ``colors``: :func:`priority_color`, :func:`h_colors` and the fixed colours;
* ``columns``: the buffers sent with ``send_columns`` on each flush;
* ``quaternions``: orientations of the capsules and boxes of the barrier geometry.
"""

from __future__ import annotations

from .cell_logger import STATUS_CODES, CellLogger
from .colors import h_colors, priority_color
from .stream import APPLICATION_ID, default_blueprint, open_stream

__all__ = [
    "APPLICATION_ID",
    "CellLogger",
    "STATUS_CODES",
    "default_blueprint",
    "h_colors",
    "open_stream",
    "priority_color",
]
