"""The safety step's first pass in one compiled call: kinematics, joint box, rows, fast check.

``SafetyStep`` (``services.safety.step``) runs a cycle as separate calls: ``RobotModel.compute``
(forward kinematics and the primitives' Jacobians), ``RobotModel.velocity_bounds`` and the
acceleration window (the joint box), then the filter's input checks, ``cycle_rows`` (the barrier
rows and the acceleration-aware barrier's increments) and its first pass (``fast_check``: the
clipped performance command against every row). Each of those is a compiled kernel already, but
at the paper's size the Python between them (the ``Kinematics``, ``GeometryState`` and
``BarrierRows`` objects, eleven kernel dispatches, the checks of arrays the step has just made)
costs more than the kernels' own arithmetic.

:class:`FusedRows` makes the same kernel calls, in the same order with the same arguments, from
inside one compiled function (``services.safety.kernels.step_rows``; with a static environment
also its rows, ``kernels.environment_planes`` and ``environment_boxes``, appended after the body
rows as ``filter._solve`` appends them), and hands the rows to the
filter where its own first pass would (``HierarchicalCBFFilter._after_fast_check``): the fast path
returns from there, any other cycle goes on to the stages with the same rows. The numbers are
the separate calls' bit for bit (same operations, same order; checked by
``tests/unit/test_fused.py`` on the bench states of every geometry).

It serves the calls it can answer exactly and leaves the rest to the separate calls:

* a model whose kinematics run the compiled chain (``RobotModel.kernel_constants``, taken when
  the step is built), the kernels on (``use_kernels`` of the model and the filter, read at each
  call: setting either False selects the NumPy reference, as without this module), no ``kin``
  given;
* ``q``, ``qdot_perf`` and ``dq`` float64 vectors of the joint count, the obstacles'
  arrays float64, all C-contiguous and writable: the one signature ``step_rows`` is compiled
  for (``hcbf.precompile`` and the service's warm-up compile or load it; any other array type
  would compile another specialisation, ~10 s, inside the control loop);
* every input finite and the box non-empty. Otherwise the separate calls run, and their checks
  raise the error that names what is wrong.

One difference: ``FilterResult.solve_us`` then spans the whole step (kinematics included), as
the two cannot be timed apart inside one call.

**Buffers.** ``step_rows`` writes its outputs into arrays the caller passes: numba boxing a dozen
returned arrays cost ~5 us a call (0.4-0.5 us each), a tenth of a paper-size cycle. The rows and
the box (``lo``, ``hi``, ``C``, ``lower``, ``dist``, ``normal``, ``actuated``, ``working`` and the
static rows' ``h`` and owners) live in buffers kept per layout (obstacle count, static planes and
boxes) and are overwritten by the next cycle: they serve the cycle only (no cache of the filter
keeps one; its ``_Problem`` copies what it keeps). ``h`` and ``q_clip`` are new each call, as the
result keeps them (``FilterResult.h``; ``qdot`` on the fast path). So a ``FusedRows``, like the
filter, serves one caller at a time.

**Start-up check.** numba's cache is invalidated by a change of a kernel's own source file only,
and ``step_rows`` calls the robot model's kernels from ``shared/robot/kernels.py``: after an edit
there, a cached ``step_rows`` could run the old code. :meth:`FusedRows.agrees` runs probe states
through both and compares every array bit for bit; ``SafetyStep`` uses the fused call only if
they agree (and logs a warning otherwise).
"""

from __future__ import annotations

import logging
import time

import numpy as np

from services.safety import kernels
from services.safety.barrier import BarrierRows, SphereObstacles, _obstacle_of_row
from services.safety.environment import GOLDEN_ITERATIONS, INV_PHI, Environment, EnvironmentRows
from services.safety.filter import _J_MAX, FilterResult, HierarchicalCBFFilter, _per_joint
from shared.robot.kernels import plain
from shared.robot.model import RobotModel

log = logging.getLogger(__name__)


#: No static planes or boxes: empty, read-only like an environment's own arrays (one signature).
_NO_PLANES = np.zeros((0, 3))
_NO_OFFSETS = np.zeros(0)
_NO_BOXES = np.zeros((0, 3))
_NO_BOX_AXES = np.zeros((0, 3, 3))
for _empty in (_NO_PLANES, _NO_OFFSETS, _NO_BOXES, _NO_BOX_AXES):
    _empty.setflags(write=False)


class FusedRows:
    """``step(q, qdot_perf, obstacles, dq, dt)`` through ``kernels.step_rows``, or None where the
    separate calls must answer (module doc)."""

    def __init__(self, model: RobotModel, filt: HierarchicalCBFFilter) -> None:
        self.model = model
        self.filter = filt
        self.n = model.n
        self.parts = len(model.sphere_names)
        #: The model's constants as the kernel takes them (None: the fused call is unavailable).
        self.constants = model.kernel_constants() if filt.use_kernels else None
        # dq when none is given. Writable like a caller's dq (numba would type a read-only one
        # apart: a second specialisation); the kernel never writes it.
        self._zeros = np.zeros(self.n)
        self._j_max = _per_joint(_J_MAX, self.n)
        #: Rows a static plane gives (one per core vertex of each primitive); a static box gives one
        #: per primitive.
        self._plane_rows = int(kernels.core_vertex_count(model.primitive_kinds))
        #: (obstacles, planes, boxes) -> the reused outputs of ``step_rows`` (module doc, "Buffers").
        self._buffers: dict[tuple[int, int, int], tuple[np.ndarray, ...]] = {}

    def _outputs(self, k: int, planes: int, boxes: int) -> tuple[np.ndarray, ...]:
        """``step_rows``'s outputs for ``k`` obstacles and the static planes and boxes: the
        layout's reused buffers, with a new ``h`` and ``q_clip`` (the result keeps them)."""
        key = (k, planes, boxes)
        reused = self._buffers.get(key)
        n, m = self.n, self.parts
        if reused is None:
            if len(self._buffers) > 64:
                self._buffers.clear()
            static = planes * self._plane_rows + boxes * m
            total = k * m + static
            reused = self._buffers[key] = (
                np.empty(n), np.empty(n), np.empty((total, n)), np.empty(total), np.empty((k, m)),
                np.empty((k, m, 3)), np.empty(total, dtype=bool), np.empty(total, dtype=bool), np.empty(static),
                np.empty(static, dtype=np.int64))
        lo, hi, C, lower, dist, normal, actuated, working, env_h, owner = reused
        return lo, hi, C, lower, np.empty((k, m)), dist, normal, actuated, np.empty(n), working, env_h, owner

    @property
    def available(self) -> bool:
        return self.constants is not None

    def rows(self, q, qdot_perf, obstacles: SphereObstacles, dq, dt, gamma_q: float,
             environment: Environment | None = None):
        """``kernels.step_rows``'s answer for these inputs as ``(ok, lo, hi, C, lower, h, dist,
        normal, actuated, q_clip, working, unactuated, violated, env_h, env_owner)`` and the rows'
        levels, or None when its preconditions do not hold (module doc). All arrays but ``h`` and
        ``q_clip`` are reused by the next call of the same layout ("Buffers")."""
        n = self.n
        filt = self.filter
        if not (filt.use_kernels and self.model.use_kernels):  # the NumPy reference selected since
            return None
        if not (type(obstacles) is SphereObstacles and plain(q, (n,)) and plain(qdot_perf, (n,))
                and (dq is None or plain(dq, (n,)))):
            return None
        P, V, Ro = obstacles.positions, obstacles.velocities, obstacles.radii
        k = P.shape[0]
        if not (plain(P, (k, 3)) and plain(V, (k, 3)) and plain(Ro, (k,))):
            return None
        window = dq is not None and dt is not None
        if window and type(dt) is not float:
            if not isinstance(dt, (int, float, np.floating)) or isinstance(dt, bool):
                return None
            dt = float(dt)
        normals, offsets = _NO_PLANES, _NO_OFFSETS
        centers, halves, box_axes = _NO_BOXES, _NO_BOXES, _NO_BOX_AXES
        if environment is not None:
            if environment.planes:
                normals, offsets = environment._plane_arrays()
            if environment.boxes:
                centers, halves, box_axes = environment._box_arrays()
        cfg = filt.config
        gamma, aware, any_aware, level_of_row = filt._row_layout(obstacles.priorities, self.parts)
        outputs = self._outputs(k, normals.shape[0], centers.shape[0])
        ok, unactuated, violated = kernels.step_rows(
            q, qdot_perf, self._zeros if dq is None else dq, window, dt if window else 0.0, P, V, Ro, gamma, aware,
            any_aware, float(cfg.epsilon), float(cfg.braking_fraction), self._j_max, float(gamma_q), normals, offsets,
            centers, halves, box_axes, GOLDEN_ITERATIONS, INV_PHI, float(cfg.environment_gamma), *outputs,
            *self.constants)
        if not ok:
            return None
        lo, hi, C, lower, h, dist, normal, actuated, q_clip, working, env_h, owner = outputs
        return (ok, lo, hi, C, lower, h, dist, normal, actuated, q_clip, working, unactuated, violated, env_h,
                owner), level_of_row

    def __call__(self, q, qdot_perf, obstacles: SphereObstacles, dq, dt, gamma_q: float,
                 environment: Environment | None = None) -> FilterResult | None:
        t0 = time.perf_counter_ns()
        answer = self.rows(q, qdot_perf, obstacles, dq, dt, gamma_q, environment)
        if answer is None:
            return None
        out, level_of_row = answer
        _, lo, hi, C, lower, h, dist, normal, actuated, q_clip, working, unactuated, violated, env_h, owner = out
        k, m = h.shape
        obstacle_of_row = _obstacle_of_row(k, m)
        env_rows = None
        if env_h.size:  # the static obstacles' rows follow the body rows, as filter._solve appends them
            body = k * m
            env_rows = EnvironmentRows(C[body:], lower[body:], env_h, owner, actuated[body:])
            obstacle_of_row, level_of_row = self.filter._environment_layout(h.shape, level_of_row, env_h.size)
        rows = BarrierRows(C, lower, h, dist, normal, obstacle_of_row, actuated)
        return self.filter._after_fast_check(rows, level_of_row, working, q_clip, unactuated, violated, qdot_perf,
                                             lo, hi, obstacles, env_rows, t0)

    def agrees(self, gamma_q: float) -> bool:
        """True if the fused call gives the separate calls' arrays bit for bit on probe states
        (every primitive near a body part of each level, moving towards it; with and without
        the acceleration window and ``dq``). See the module doc."""
        if not self.available:
            return False
        try:
            return self._agrees(gamma_q)
        except Exception:  # noqa: BLE001 - a failed check leaves the separate calls, never a crash
            log.exception("safety: the fused step's start-up check failed; using the separate calls")
            return False

    def _agrees(self, gamma_q: float) -> bool:
        from services.safety.step import acceleration_window

        model, filt, n = self.model, self.filter, self.n
        cfg = filt.config
        rng = np.random.default_rng(7)
        # Two planes the probes' primitives are near (one tilted) and a turned box, for the
        # environment's rows.
        planes = Environment.from_config([
            {"type": "plane", "name": "probe-floor", "normal": [0, 0, 1], "point": [0, 0, 0.2]},
            {"type": "plane", "name": "probe-wall", "normal": [0.6, 0.8, 0], "point": [0, -0.3, 0]},
            {"type": "box", "name": "probe-box", "center": [0.4, 0.1, 0.4], "half_extents": [0.1, 0.15, 0.2],
             "axes": [[0.8, 0.6, 0], [-0.6, 0.8, 0], [0, 0, 1]]}])
        for probe in range(4):
            environment = planes if probe % 2 else None
            q = model.q_mid + rng.uniform(-0.5, 0.5, n) * (model.q_max - model.q_min) * 0.8
            kin = model.compute(q)
            anchors = kin.geometry.a[rng.integers(0, self.parts, size=3)] if self.parts else np.zeros((3, 3))
            direction = rng.normal(size=(3, 3))
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
            obstacles = SphereObstacles(anchors + 0.12 * direction, -0.8 * direction, np.full(3, 0.05),
                                        np.array([0, 1, 2]))
            qdot_perf = rng.normal(scale=0.8, size=n)
            dq = None if probe == 0 else rng.normal(scale=0.3, size=n)
            dt = 0.004 if probe == 2 else None
            answer = self.rows(q, qdot_perf, obstacles, dq, dt, gamma_q, environment)
            if answer is None:
                return False
            (_, *fused), _ = answer
            lo, hi = model.velocity_bounds(kin.q, gamma_q)
            if dq is not None and dt is not None:
                lo, hi = acceleration_window(lo, hi, dq, model.a_max, dt)
            rows, _ = filt.cycle_rows(kin.geometry, obstacles, dq, model.a_max, v_max=model.v_max)
            C, lower, actuated = rows.C, rows.lower, rows.actuated
            env = planes.rows(kin.geometry, cfg.environment_gamma, cfg.epsilon) if environment else None
            if env is not None:
                C, lower, actuated = np.vstack([C, env.C]), np.concatenate([lower, env.lower]), \
                    np.concatenate([actuated, env.actuated])
            q_clip, working = np.empty(n), np.empty(lower.shape[0], dtype=bool)
            unactuated, violated = kernels.fast_check(C, lower, actuated, qdot_perf, lo, hi, q_clip, working)
            separate = (lo, hi, C, lower, rows.h, rows.distance, rows.normal, actuated, q_clip, working, unactuated,
                        violated, np.zeros(0) if env is None else env.h,
                        np.zeros(0, dtype=np.int64) if env is None else env.obstacle_of_row)
            if env is not None and not env.h.size:
                return False  # the probe environment must give rows
            for name, a, b in zip(("lo", "hi", "C", "lower", "h", "distance", "normal", "actuated", "q_clip",
                                   "working", "unactuated", "violated", "environment h", "environment owner"),
                                  fused, separate):
                if not np.array_equal(np.asarray(a), np.asarray(b)):
                    log.warning("safety: the fused step's %s differs from the separate calls' (probe %d): "
                                "a stale numba cache? Using the separate calls.", name, probe)
                    return False
        return True
