"""Hierarchical control-barrier-function safety filter (Eq. 14-15), solved with ProxSuite.

Decision variable ``x = [qdot; delta]``: the joint velocities and one relaxation variable per
relaxed *group* of CBF rows. The QP of one cycle is::

    min   w_perf ||qdot - qdot_perf||^2 + sum_g beta_g delta_g^2
    s.t.  (A_ij J_j) qdot + delta_g(i) >= -gamma_i h'_ij + A_ij pdot_i    for every pair (i, j)
          qdot_lo(q) <= qdot <= qdot_hi(q)                               (joint box)
          0 <= delta_g <= delta_max_g

with ``h'`` the barrier of ``services.safety.barrier`` (``h``), reduced by the braking distance on
the levels where the acceleration-aware barrier is on (:func:`braking_reduction`, below).

Modes:

* ``hcbf`` (the paper's Eq. 15, generalised to any number of levels): rows of priority level 0
  (e.g. the head) are strict (no delta); each lower level ``k`` shares one ``delta_k`` with weight
  ``beta_k`` and optional cap ``delta_max_k`` (Fig. 11). A weighted sum: relaxing level 1 is
  traded against tracking, so with the paper's weights (beta 500/250 vs 200) the filter relaxes a
  body part it could have kept clear whenever that is cheaper than deviating from the task.
* ``cbf`` (the paper's baseline, Eq. 14): every row strict, no relaxation.
* ``lexicographic``: the same rows, solved as a sequence of QPs instead of one weighted sum::

      stage 0:  all rows strict (Eq. 14). Solved -> done (nothing needs relaxing).
      stage k (each relaxed level k = 1, 2, ... present, in priority order):
          delta_k* = argmin  delta_k^2 + mu (||qdot - qdot_perf||^2 + sum_{j<k} delta_j^2)
              s.t. environment and level-0 rows strict,
                   level-j rows with 0 <= delta_j <= delta_j* + tol_j   (j < k, fixed before;
                                                                   strict if delta_j* = 0),
                   level-k rows with 0 <= delta_k <= delta_max_k,
                   levels > k ignored, joint box
      tracking: min ||qdot - qdot_perf||^2 + sum_k beta_k delta_k^2
              s.t. every level k with 0 <= delta_k <= delta_k* + tol_k, box

  ``delta_k*`` is the smallest largest violation of level ``k`` that the levels above allow:
  level ``k`` is given up (relaxed) only by as much as it cannot be kept, and never to make
  tracking cheaper. ``mu = 1 / lexicographic_ratio`` (1e-6) only regularises the stage (unique
  ``qdot``); centred at ``qdot_perf`` it makes ``delta_k*`` exceed the exact minimum by about
  ``mu ||qdot - qdot_perf|| / sigma`` (``sigma`` the rows' sensitivity: large near singular
  configurations), so a stage is solved again with the regulariser centred at its previous
  answer (the excess then shrinks by the same factor again) until a lower bound certifies it:
  weak duality with the polished answer's multipliers gives ``LB <= delta_k*`` exactly
  (``_stage_lower_bound``), and a pass whose violation ``v`` has ``v - LB <= tol_k`` needs no
  other (at most ``lexicographic_passes``, 3; on the bench's states 6-10 % of the stages need a
  second pass and ~0.5 % all three). A stage still uncertified after them (slow passes near
  degenerate optima, where the regularised multipliers give no bound) is re-centred once more at
  its exact LP optimum (``_stage_lp_point``: ``kernels.stage_lp``, an active-set LP from the
  stage's last pass, ~15-80 us; HiGHS by ``services.safety.stage_lp`` where it finds none and on
  the NumPy path, ~0.2-0.8 ms; attempt ``lex<k>:lp``; 1-4 of 1200 cycles a bench case).
  The tolerance ``tol_k = lexicographic_tolerance + 1e-3 delta_k*`` covers what is left. A stage
  whose previous answer already keeps level ``k`` (violation 0) is skipped. Each pass is one
  iteration-capped working-set QP, so a cycle costs at most ``2 + 4 levels`` bounded solves.

  Stage 0's ProxSuite solve is *deferred* (``lexicographic_defer``): most strict stages that no
  guessed active set answers (``polish_guess``) are infeasible, and ProxSuite then spends ~100 us
  on its Farkas proof (on the bench's 2000 ``paper`` states: 37 such stages, 3 feasible; 29 are
  proven infeasible as below and never solved). So stage 0 first gets only the guesses and
  the pairwise test; if neither decides, the relaxed stages run, and a solved stage ``k`` whose
  lower bound is ``LB > relaxed_tolerance`` proves stage 0 infeasible (every velocity of the
  box that keeps the strict rows breaks a level-``k`` row by ``LB``; stage 0 keeps all of them).
  Without such a proof, stage 0 is solved after the relaxed stages (when every level was kept,
  or a stage failed) and its answer, if any, is the cycle's (stage ``primary``): the same
  answer as solving it first, as a test over random states checks; only the order differs
  (attempt ``primary:deferred``, then ``primary:solved`` / ``primary:not-solved`` if it ran).
  If a level's cap makes its stage
  infeasible, the stage is solved uncapped (status ``degraded``); if any later stage fails, the
  previous stage's answer is kept (stage ``lexicographic_partial``, status ``degraded``, the
  failure in ``attempts``). If the first relaxed stage fails, the paper's weighted problem is
  tried (better conditioned; status ``degraded`` when it solves, since it is not the staged
  answer), then the hcbf fallback chain below (secondary, last resort, stop).

  Beside Eq. 15: the paper's weighted slack equals the lexicographic answer only in the limit
  ``beta_1 >> beta_2 >> ... >> w_perf`` (Proposition 2 as beta grows); the staged form gets that
  limit exactly, at the cost of one QP per violated level.

Acceleration-aware barrier (per level, ``acceleration_aware``; default on for level 0). A
velocity-level barrier lets the arm close on a body part as fast as ``gamma h`` allows, then
finds it cannot turn away inside the acceleration window. With the current joint velocity
``dq``, the row's escape speed ``e = sum_i |(A J)_i| v_max_i`` (the fastest it can open), its
closing speed ``v_c = max(0, min(A pdot, e) - A J dq)`` and its deceleration capability
``a_r = kappa sum_i |(A J)_i| a_max_i`` (jerk likewise; ``kappa = braking_fraction``), the barrier
is reduced by the row's jerk-limited stopping distance
(``shared.robot.braking.stop_distance_from_cruise``)::

    h'_ij = h_ij - d_stop(v_c; a_r, j_r)        (~ v_c^2 / (2 a_r))

so the row demands separation early enough that the robot can still reach the speed that keeps
it (the body part's approach, or the robot's own approach braked to zero) within the
acceleration limit: the braking term of ISO/TS 15066's separation distance, which wave 2 gives
to the barrier (the margin covers the body part's own motion, ``services.safety.separation``).
At rest next to a slow body part the reduction is negligible (0.1 m/s, a_r 2.5 m/s^2: 2 mm); a
fast approach starts braking sooner. An approach faster than ``e`` cannot be outrun by any
braking, so only its part up to ``e`` counts: counting it in full tightened rows exactly where
they could not be kept, which made the strict level infeasible sooner without keeping it
(Table 3 hard seed 12: red -0.030 m against -0.002 m with the velocity-level barrier; a 2 m/s
hand: -0.050 against -0.001 m). Measured with the cap (docs/results.md): a fast hand seen late
is kept off the robot where the velocity-level barrier lets it touch; on Table 3's chasing
spheres red is lost in the same runs as without it (where it is LP-infeasible). The paper's
experiments use the velocity-level barrier (``acceleration_aware: {}``).

Because ``H`` is diagonal on ``qdot``, the box-only minimiser is ``clip(qdot_perf, lo, hi)``; when
that point already satisfies every row with ``delta = 0`` it *is* the optimum and the QP is
skipped (the common case with nobody near the robot).

Fallback chain, taken whenever a QP is not ``PROXQP_SOLVED`` (ProxSuite reports infeasible
problems as ``MAX_ITER_REACHED``, so every solve is iteration-capped) or its answer breaks a
strict row or the box:

1. ``primary``  - the problem above. Status ``ok`` (no relaxation used) or ``relaxed``.
2. ``secondary`` - the paper's secondary mechanism: the *most imminent* level-0 obstacle (smallest
   time to contact, then smallest h) keeps strict rows; the other level-0 obstacles are relaxed
   with a weight far above every lower level; lower levels keep their weights but lose their caps.
   Status ``degraded``. (Skipped when it would equal the primary problem.)
3. ``last_resort`` - every level relaxed, weights strictly decreasing with priority (level 0
   heaviest), no caps: always feasible. Status ``infeasible``. In ``cbf`` mode this step is
   priority-blind (one shared delta for all rows), which is what a plain CBF can do.
4. ``stop`` - if even that fails numerically: the box point closest to zero velocity.
   Status ``infeasible``.

The returned velocity is always finite and inside the box; environment rows are strict in every
stage of every mode.

Infeasible stages are recognised cheaply, without changing any outcome (a stage only ends early
when no answer of it could pass its strict-row test, which accepts violations up to
``check_tolerance``): a strict row whose largest value over the box is below its bound by more
than that tolerance skips the stage's QP (row-wise Farkas); before the stage's first ProxSuite
solve, two strict rows that no velocity of the box satisfies together end it (pairwise Farkas,
exact: ``services.safety.reach``; 41 of the bench's 60 infeasible strict stages); and in the
primary, secondary and first relaxed lexicographic solves, a Farkas certificate built from
ProxSuite's dual iterate and checked exactly here ends the stage (tried after ``polish_iter``
outer iterations, each doubling of it, and ``probe_iter``). Most fallbacks thus cost one or two
QPs instead of two or three iteration-capped ones. In lexicographic mode the weighted primary
is not tried again when it is known to fail: without a relaxed level it is the strict stage
already tried, and when the first relaxed stage's strict rows (environment, level 0: the
weighted primary's) were proven infeasible, so are its (``primary:skipped``).

Every solve is also cut short once its active set is known (``polish``): after ``polish_iter``
outer iterations (then after each doubling) the exact optimum of the active set ProxSuite's
multipliers show is computed and, if it passes the full KKT test, is the answer
(``services.safety.polish``). Otherwise the solve continues from its iterate. Half the ProxSuite
iterations of the benchmark's states are saved this way (primary solves: 11.5 -> 5.6 outer
iterations on average, lexicographic cycles 108 -> 53), the answers are exact rather than within
``eps_abs`` (no excursion out of the box), and reproducible: without it, with ``primary_mu_in``
1e-3, ``hcbf eval table3`` came out in one of two variants of its last digits from run to run,
as ProxSuite's arithmetic does when its buffers' alignment changes.

Most QPs need no ProxSuite call at all (``polish_guess``): the same KKT test is first applied to
guessed active sets, the set the cycle's previous polished QP ended with (a re-centred pass, the
next working-set round or stage) and the set the box-only optimum ``clip(qdot_perf)`` suggests
(the rows it violates, the bounds it is clipped at), each corrected for up to 8 rounds
(``polish.GUESS_ROUNDS``). A point that passes *is* the QP's unique optimum, so a guess changes
no answer ProxSuite would have found; it can also find the optimum of a QP ProxSuite does not
solve within its cap (that stage then succeeds instead of falling back). On the bench's
``paper`` states 78-86 % of the QPs were answered this way (before the warm start below).
Those left are the hard ones (staged solves: ProxSuite took 10-25 outer iterations on them,
~5.4 us each), and they go to the dual active-set method next (``dual_active_set``: Goldfarb-Idnani's,
``services.safety.dual_active_set``), which adds the most violated constraint at each step and
ends in finitely many: at the optimum, whose active set then goes through the same KKT test, or
at a Farkas certificate, which the exact test of
``_certified_infeasible`` must accept (strict rows only: the stage's strict rows are infeasible,
as a ProxSuite-dual certificate would show; strict and capped relaxed rows: this QP is). On the
bench's states it answered every QP the guesses left, in 9-15 steps (median), so ProxSuite
runs only when it decides nothing (past ``dual_active_set.STEPS``, or an answer a test
refuses); ProxSuite remains the solver of those, with everything below (probe, polish points,
caps).

Where the cycle already has a polished set (``dual_warm_start``), the dual method is tried first,
warm from that set (``dual_active_set``, "Warm start"): for the next working-set round the QP
is the last one with rows added, so that set is dual feasible and only the added rows are left
(the guesses from it failed ~85 % of the time there: the polish changes the set one entry a
round); for a re-centred pass or the next stage it is a start whose multipliers are checked (not
dual feasible: the cold start). Its answer goes through the same tests. On the ``fr3_hand``
bench's 30 slowest cycles it cut a grown round's QP from 26 us to 15 on average (45 rounds: a
guess that mostly failed, then ~14 cold steps, against ~6 warm ones); stages and points stayed
the same to rounding (README, session 15).

First uses are paid before the loop (``warm_up``: every stage once on a point robot, so every
kernel is loaded in the argument types the filter passes, and the QP objects of up to 4 groups x
64 rows created): otherwise the first cycle to reach a staged or fallback stage was 4-10 ms late.

Per cycle, the padded QP is filled and each working-set answer checked by compiled kernels
(``services.safety.kernels``; the NumPy code beside them is the reference, ``HCBF_KERNELS=0``
or ``use_kernels = False`` selects it). A stage's working-set rounds run in one compiled call
(``kernels.working_set``: fill, guesses, dual method, check) as long as no QP needs ProxSuite;
only then does the Python loop take over, from that round, into buffers preallocated per QP
shape (ProxSuite's objects are updated in place). What a call needs that does not change between
cycles is built once: the compiled solvers' constants and settings (taken when the filter is
built), the rows' levels and gains per obstacle layout, a lexicographic stage's problem per
layout (posed with the cycle's caps); an answer's status and ``deltas`` come from one compiled
pass over its rows (``kernels.violations``).

The staged solves of ``lexicographic`` mode run in one compiled call too
(``kernels.lexicographic``: stage 0, the relaxed stages with their re-centred passes and lower
bounds, the deferred strict stage, tracking), with the Python driver
(``_lexicographic_python``) as its reference: the same stages, attempts, counts and points bit
for bit (``tests/unit/test_lexicographic_kernel.py``); both take a stage's exact LP point from
the same kernel (``kernels.stage_lp``). A stage that needs ProxSuite, or whose LP the kernel
does not solve, hands the cycle back to the Python driver, which starts it again from the state
the call was given (the call undoes what it wrote: working set, previous active set, QP tally)
and asks HiGHS for the LP point; on the bench's states none of ~1500 calls a case.
``compiled_lexicographic = False`` selects the Python driver.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
import proxsuite

from services.safety import dual_active_set, kernels, polish, reach
from services.safety.barrier import (
    MAX_LEVEL,
    BarrierRows,
    FilterInputError,
    SphereObstacles,
    _finite_array,
    _obstacle_of_row,
    geometry_rows,
)
from services.safety.environment import EnvironmentRows
from shared.config_fields import bounded, check_bounds
from shared.robot import braking, limits
from shared.robot.geometry import GeometryState

#: Level of the environment rows (static obstacles): above level 0, strict in every stage.
ENVIRONMENT_LEVEL = -1

Mode = Literal["hcbf", "cbf", "lexicographic"]
MODES = ("hcbf", "cbf", "lexicographic")
#: The mode of the services and of scenario files that name none (``FilterSection``,
#: ``services.safety.params``): docs/results.md, "The services' default mode". ``FilterConfig``
#: itself keeps the paper's ``hcbf`` for direct callers.
DEFAULT_MODE: Mode = "lexicographic"
STATUSES = ("ok", "relaxed", "degraded", "infeasible")

#: Default joint acceleration / jerk limits of the acceleration-aware barrier (FR3, every joint).
_A_MAX = float(limits.A_MAX.max())
_J_MAX = float(limits.J_MAX.max())
_V_MAX = float(limits.V_MAX.max())

_SOLVED = proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
#: ``kernels.answer_qp``'s outcomes: a guessed set's optimum, the dual active-set method's, its
#: proof that the strict rows are infeasible, or that the QP's rows are (0: ProxSuite's turn).
_GUESSED, _DUAL_SOLVED, _DUAL_STRICT_INFEASIBLE, _DUAL_INFEASIBLE = 1, 2, 3, 4
#: ``kernels.working_set``'s outcomes (``_solve_working_set``).
(_WS_PROXSUITE, _WS_SOLVED, _WS_STRICT_BROKEN, _WS_OUT_OF_REACH, _WS_STRICT_INFEASIBLE, _WS_INFEASIBLE,
 _WS_ROUNDS) = range(7)
#: No relaxation groups (``_certified_infeasible``: strict rows only).
_NO_GROUPS = np.zeros(0)
_NO_GROUPS.setflags(write=False)
#: ProxSuite's default initial inequality penalty (``settings.default_mu_in``).
_PROXSUITE_MU_IN = 0.1

_NO_VIOLATIONS = (None, None)  # ``HierarchicalCBFFilter._viol_of`` before any answer of the cycle


def _dual_mode(cfg: FilterConfig) -> int:
    """The solvers' ``dual`` argument (``kernels.DUAL_OFF`` / ``DUAL_COLD`` / ``DUAL_WARM``)."""
    if not (cfg.polish and cfg.dual_active_set):
        return kernels.DUAL_OFF
    return kernels.DUAL_WARM if cfg.dual_warm_start else kernels.DUAL_COLD


def _exact(arr, shape: tuple[int, ...]) -> bool:
    """``arr`` is already what ``_finite_array`` returns (float64 ndarray of this shape)."""
    return type(arr) is np.ndarray and arr.dtype == np.float64 and arr.shape == shape


@dataclass
class FilterConfig:
    """Parameters of the hierarchical CBF filter (defaults: the paper's Section 4.1)."""

    mode: Mode = bounded("hcbf", choices=MODES)
    #: CBF gain per priority level (alpha(h) = gamma h); levels not listed use ``gamma_default``.
    gamma: dict[int, float] = bounded(default_factory=dict, gt=0.0)
    gamma_default: float = bounded(1.0, gt=0.0)
    #: Relaxation weight per level >= 1; levels not listed use ``beta_default``.
    beta: dict[int, float] = bounded(default_factory=lambda: {1: 500.0, 2: 250.0, 3: 125.0}, gt=0.0)
    beta_default: float = bounded(100.0, gt=0.0)
    #: Optional cap on each level's relaxation variable (Fig. 11).
    delta_max: dict[int, float] = bounded(default_factory=dict, gt=0.0)
    #: Weight of the performance term ||qdot - qdot_perf||^2.
    performance_weight: float = bounded(200.0, gt=0.0)
    #: Safety margin eps of Eq. 11 (m). 0.02 for the services and new scenarios; the paper's
    #: experiments set their own value (0) explicitly (``services.safety.params``).
    epsilon: float = bounded(0.02, ge=0.0, unit="m")
    #: CBF gain of the static-obstacle (environment) rows.
    environment_gamma: float = bounded(1.0, gt=0.0)
    #: Weight of relaxed level-0 rows in the fallbacks, and the factor between levels there.
    fallback_top_weight: float = bounded(1.0e6, gt=0.0)
    fallback_level_ratio: float = bounded(10.0, gt=1.0)
    #: ProxSuite settings. ``max_iter`` caps the outer (ALM) iterations and ``max_iter_in`` the
    #: inner ones. Over 2280 solved random paper-size problems the outer count had median 6,
    #: p99 12 and max 17; an infeasible problem runs until the cap, so the cap bounds the time
    #: of every call (about 1 ms per failing solve here).
    max_iter: int = bounded(25, ge=1)
    max_iter_in: int = bounded(20, ge=1)
    #: Each primary / secondary solve pauses after this many outer iterations (most problems
    #: are solved by then: 97% of the bench's), as after each ``polish_iter`` point. If not
    #: solved, a Farkas certificate from its dual iterate may prove the strict rows infeasible
    #: in the box (the stage then fails without the rest of the cap); otherwise the solve
    #: continues from its iterate (warm start) up to ``max_iter`` (``_solve_qp``). >= max_iter:
    #: off (no probe, no Farkas test).
    probe_iter: int = bounded(12, ge=1)
    eps_abs: float = bounded(1.0e-7, gt=0.0)
    #: ProxSuite's initial inequality penalty (``default_mu_in``) in the primary solves. The
    #: problem is handed over well scaled (H = 2 I, unit rows), where 1e-3 needs fewer ALM
    #: iterations than ProxSuite's own 0.1 (bench QPs: median 5 instead of 9 outer, 39 instead of
    #: 58 us) at the same accuracy (against eps 1e-11 solves: median error 1e-8, max 1e-5 for
    #: both). It became the default with ``polish``: before, ``hcbf eval table3`` came out in one
    #: of two variants of its last digits from run to run (module doc). The secondary and the
    #: last resort keep 0.1 (1e-2 and 1e-3 there saved < 5 % of the iterations).
    primary_mu_in: float = bounded(1e-3, gt=0.0)
    #: The same for the lexicographic stages and their tracking solve. Once guessed active sets
    #: answer most QPs, those left to ProxSuite are the hard ones, where 1e-3 saves 14 % of the
    #: bench's iterations (1214 -> 1041 over the 1000 ``paper`` states).
    lexicographic_mu_in: float = bounded(1e-3, gt=0.0)
    #: Start each solve from the previous cycle's solution (consecutive cycles are similar).
    warm_start: bool = False
    #: Replace each QP's answer by the exact optimum of the active set ProxSuite's multipliers
    #: identify, when that point passes the KKT test (``services.safety.polish``): exact and
    #: reproducible answers, and an iterate that has the active set right counts as solved.
    polish: bool = True
    #: With ``polish``, each solve first runs at most this many outer iterations, then tries the
    #: polish (and again after each doubling of it); only if that fails does it carry on (its
    #: iterate as the warm start).
    polish_iter: int = bounded(3, ge=1)
    #: With ``polish``, first try the active set the box-only optimum suggests (the rows it
    #: violates, the bounds it is clipped at; ``polish.guess_multipliers``): if its point passes
    #: the KKT test it is the optimum, and ProxSuite is not called for this QP.
    polish_guess: bool = True
    #: Accepted violation of a strict row or of the box by a "solved" answer.
    check_tolerance: float = bounded(1.0e-5, gt=0.0)
    #: Relaxation below this counts as none (status ok rather than relaxed).
    relaxed_tolerance: float = bounded(1.0e-6, gt=0.0)
    #: Rounds of working-set growth before a stage gives up (each round is one QP).
    working_set_rounds: int = bounded(8, ge=1)
    #: Acceleration-aware barrier per level (module doc): h reduced by the row's braking distance.
    #: On for level 0 by default; the paper's experiments switch it off (velocity-level barrier).
    acceleration_aware: dict[int, bool] = field(default_factory=lambda: {0: True})
    #: Fraction kappa of a row's full deceleration capability the braking distance assumes
    #: (several rows and joints share the same acceleration budget; Jdot is neglected).
    braking_fraction: float = bounded(0.5, gt=0.0, le=1.0)
    #: Lexicographic mode: weight ratio of the stage's level to its regulariser (1 / mu), and the
    #: absolute tolerance (m/s, the rows' unit) a fixed level may exceed its optimum by later.
    lexicographic_ratio: float = bounded(1.0e6, ge=10.0)
    lexicographic_tolerance: float = bounded(1.0e-4, gt=0.0, unit="m/s")
    #: Lexicographic mode: most solves of one stage (the first, then re-centred passes, each
    #: taken only while the stage's delta is not certified within tolerance of its optimum).
    lexicographic_passes: int = bounded(3, ge=1)
    #: Lexicographic mode, with ``polish_guess``: when no guess answers the strict stage, its
    #: ProxSuite solve waits until the relaxed stages have shown it might succeed (module doc).
    lexicographic_defer: bool = True
    #: With ``polish``: a QP no guessed active set answers goes to the dual active-set method
    #: (``services.safety.dual_active_set``) before ProxSuite. Its optimum counts only if it
    #: passes the polish's KKT test, its proof of infeasibility only if the exact Farkas test
    #: (``_certified_infeasible``) accepts it; otherwise ProxSuite solves the QP as before.
    dual_active_set: bool = True
    #: With ``dual_active_set``: when the cycle has a polished active set (the last QP's, for a
    #: working-set round with rows added, a re-centred pass or the next stage), the dual method
    #: starts from it first, before the guesses (``dual_active_set``, "Warm start"); a start that
    #: is not dual feasible is a cold start. Off: the guesses, then the cold start only.
    dual_warm_start: bool = True

    def validate(self) -> None:
        check_bounds(self, "safety.")
        for level, value in self.acceleration_aware.items():
            if not isinstance(level, (int, np.integer)) or isinstance(level, bool) or not 0 <= level:
                raise ValueError(f"safety.acceleration_aware: level {level!r} must be an integer >= 0")
            if not isinstance(value, (bool, np.bool_)):
                raise ValueError(f"safety.acceleration_aware[{level}] must be true or false, got {value!r}")
        for name in ("gamma", "beta", "delta_max"):
            for level in getattr(self, name):
                if not isinstance(level, (int, np.integer)) or level < 0:
                    raise ValueError(f"safety.{name}: level {level!r} must be an integer >= 0")
        if 0 in self.beta or 0 in self.delta_max:
            raise ValueError("safety.beta / safety.delta_max: level 0 is strict and takes no relaxation")

    def gamma_of(self, level: int) -> float:
        return float(self.gamma.get(int(level), self.gamma_default))

    def beta_of(self, level: int) -> float:
        return float(self.beta.get(int(level), self.beta_default))


@dataclass
class FilterResult:
    """One cycle of the filter: the safe command and why it is what it is."""

    qdot: np.ndarray  # (n,) safe joint velocity, finite, inside the box
    status: str  # ok | relaxed | degraded | infeasible
    stage: str  # fast | primary | lexicographic | lexicographic_partial | secondary | last_resort | stop
    h: np.ndarray  # (k, m) barrier value per (obstacle, robot sphere) at this state
    deltas: dict[int, float]  # relaxation actually used per priority level (>= 0)
    iterations: int  # ProxSuite iterations over all solves of this cycle
    solve_us: float  # wall time of the whole filter call (fused first pass: of the whole step, services.safety.fused)
    qp_us: float  # wall time inside ProxSuite (its init/update and solve calls)
    attempts: list[str] = field(default_factory=list)  # stages tried, with their outcome
    #: QPs posed in this cycle (every working-set round of every stage tried), and how many of
    #: them a guessed active set answered without ProxSuite (``FilterConfig.polish_guess``).
    qps: int = 0
    guessed: int = 0
    #: Of the others, how many the dual active-set method answered or proved infeasible without
    #: ProxSuite (``FilterConfig.dual_active_set``).
    dual: int = 0
    imminent: int = -1  # obstacle index raised in the secondary stage, if any
    #: Smallest barrier value per static obstacle (name -> h), empty without an environment.
    environment_h: dict[str, float] = field(default_factory=dict)
    #: Violated rows that no joint velocity can change (fixed base, joint-1 axis): reported,
    #: never constraining the QP.
    unactuated_violations: int = 0

    def min_h_per_obstacle(self) -> np.ndarray:
        return self.h.min(axis=1) if self.h.size else np.full(self.h.shape[0], np.inf)


@dataclass
class _Problem:
    """A QP instance in the layout of one fallback stage."""

    stage: str
    group_of_row: np.ndarray  # (rows,) relaxation group per row, -1 = strict
    group_weight: np.ndarray  # (g,)
    group_cap: np.ndarray  # (g,) upper bound (inf = none)
    imminent: int = -1  # obstacle kept strict by the secondary stage
    #: (rows,) rows taking part (None = all); lexicographic stages ignore the levels below theirs.
    active: np.ndarray | None = None
    #: Weight of the tracking term in this stage (None = ``performance_weight``).
    performance_weight: float | None = None
    #: One of the lexicographic stages ``lex<k>`` (not its final ``tracking``): the solver gives
    #: it the long iteration cap.
    staged: bool = False
    #: Try the Farkas certificate in this stage's solves (as in the primary and secondary): the
    #: first relaxed lexicographic stage, whose strict rows (environment, level 0) are the
    #: weighted primary's, so a proof there spares that stage.
    farkas: bool = False
    #: A lexicographic stage's own level: its relaxation group (the one it minimises).
    stage_group: int = -1
    #: Answer only from a guessed active set: when no guess passes the KKT test (and the pairwise
    #: test proves nothing), the QP is "not solved" without a ProxSuite call. The lexicographic
    #: strict stage's first try (``_lexicographic``: its ProxSuite solve is deferred).
    guess_only: bool = False

    def __post_init__(self) -> None:
        # Writable and C-contiguous, whatever built it: the kernels then see one argument type,
        # the one ``kernels.lexicographic`` passes for the stages it builds itself (numba types a
        # read-only array apart: a second compiled version of every solver kernel). A problem may
        # be shared between cycles (layouts): no kernel writes to it.
        for name in ("group_of_row", "group_weight", "group_cap", "active"):
            arr = getattr(self, name)
            if arr is not None and not (arr.flags.writeable and arr.flags.c_contiguous):
                setattr(self, name, np.array(arr, order="C"))

    def with_caps(self, caps: np.ndarray) -> _Problem:
        """This problem with other caps (a new writable array), without ``__init__``: the
        lexicographic stages pose one per stage and cycle from a cached layout, and a dataclass's
        ``__init__`` and ``__post_init__`` cost more than the rest of that."""
        problem = _Problem.__new__(_Problem)
        problem.__dict__.update(self.__dict__)
        problem.group_cap = caps
        return problem


class _Workspace:
    """Preallocated padded QP data of one ProxSuite object (``(nv, bucket)`` key), filled in place.

    ``k`` is the number of rows the last fill used: rows ``k..bucket`` hold the padding
    (``0 qdot >= -inf``). ``H`` (``2 I``) and ``upper`` (``+inf``) never change."""

    __slots__ = ("H", "C", "lower", "upper", "g", "l_box", "u_box", "c", "z", "act_rows", "act_state", "act_lam", "k",
                 "max_iter", "mu_in")

    def __init__(self, nv: int, bucket: int) -> None:
        self.H = 2.0 * np.eye(nv)
        self.C = np.zeros((bucket, nv))
        self.lower = np.full(bucket, -np.inf)
        self.upper = np.full(bucket, np.inf)
        self.g = np.zeros(nv)
        self.l_box = np.zeros(nv)  # [qdot_lo; 0]
        self.u_box = np.zeros(nv)  # [qdot_hi; cap / c]
        self.c = np.zeros(nv)  # c_g per relaxation group (the first nv - n entries)
        self.z = np.zeros(bucket + nv)  # guessed multipliers (``polish.guess_multipliers``)
        self.act_rows = np.zeros(nv + 1, dtype=np.int64)  # the polished answer's active set
        self.act_state = np.zeros(nv, dtype=np.int64)
        self.act_lam = np.zeros(nv)
        self.k = 0
        self.max_iter = -1
        self.mu_in = -1.0


class HierarchicalCBFFilter:
    """The safety QP, transport-free. ``solve`` is one control cycle."""

    def __init__(self, n_joints: int, config: FilterConfig | None = None) -> None:
        self.n = int(n_joints)
        self.config = config or FilterConfig()
        self.config.validate()
        # One ProxSuite object per problem shape, created on first use and updated afterwards.
        self._qps: dict[tuple[int, int], proxsuite.proxqp.dense.QP] = {}
        self._ws: dict[tuple[int, int], _Workspace] = {}
        self._ones: dict[int, np.ndarray] = {}
        self._layouts: dict = {}  # (levels, rows) -> primary / last-resort problems (``_stages``)
        #: (levels, rows, spheres, imminent) -> the secondary problem; (levels, rows, spheres, its
        #: levels, the relaxed ones, their weights, the stage and its settings) -> a lexicographic
        #: stage's problem without its caps (``_Problem.with_caps``).
        self._secondaries: dict = {}
        self._stage_layouts: dict = {}
        self._relaxed_levels: dict[bytes, list[int]] = {}  # obstacles' levels -> the relaxed ones, sorted
        #: (obstacles' levels, parts) -> each obstacle's gamma and braking flag, any flag, each row's level
        self._row_layouts: dict = {}
        self._env_layouts: dict = {}  # ``_environment_layout``
        # rows -> the lexicographic strict stage: (its guess-only first try, its full solve)
        self._strict_problems: dict[int, tuple[_Problem, _Problem]] = {}
        self._viol_of: tuple = _NO_VIOLATIONS  # (qdot, its ``_violations``) of the last call
        self._per_level = np.zeros(MAX_LEVEL + 1)  # ``kernels.violations``'s output
        self._stage_lp_solver = None  # ``_stage_lp`` (created on first use: HiGHS's import takes ~0.2 s)
        #: ``kernels.stage_lp``'s step cap (a test sets 0 to take the hand-back to HiGHS).
        self._lp_steps = kernels.LP_STEPS
        #: What an unsolved stage returns as its velocity: never used (every caller tests
        #: ``solved``), NaN and read-only so that it could not pass for an answer.
        self._no_answer = np.full(self.n, np.nan)
        self._no_answer.flags.writeable = False
        self._initial_guess = (
            proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            if self.config.warm_start
            else proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
        )
        #: Compiled QP bookkeeping (False: the NumPy reference path; ``services.safety.kernels``).
        self.use_kernels = kernels.ENABLED
        cfg = self.config
        levels = range(MAX_LEVEL + 1)
        self._gamma_table = np.array([cfg.gamma_of(lv) for lv in levels])
        self._beta_table = np.array([cfg.beta_of(lv) for lv in levels])
        self._cap_table = np.array([cfg.delta_max.get(lv, np.inf) for lv in levels])
        self._braking_table = np.array([bool(cfg.acceleration_aware.get(lv, False)) for lv in levels])
        # The active set of the cycle's last polished QP, as indices of the cycle's rows (count
        # first) and the joints' box state: the first guess of its next QP (``_guessed``).
        self._prev_rows = np.zeros(self.n + MAX_LEVEL + 4, dtype=np.int64)
        self._prev_state = np.zeros(self.n, dtype=np.int64)
        self._prev_lam = np.zeros(self.n + MAX_LEVEL + 3)  # their multipliers (scaled QP)
        self._last_polished = False  # the last QP's answer is that polished point
        self._proven_infeasible = False  # the last working-set solve's strict rows: proven infeasible
        self._pairs_tested = False
        # This cycle's QPs posed, answered by a guess, by the dual method: those of the Python loop
        # (``_solve_qp``) and those ``kernels.working_set`` answered (added up in place).
        self._qp_count = [0, 0, 0]
        self._tally = np.zeros(3, dtype=np.int64)
        # The compiled solvers' constants (``polish``, ``dual_active_set``) as they are when the
        # filter is built, and ``kernels.working_set``'s arguments after the stage's own: the same
        # for every call of this filter (~15 lookups a call spared).
        self._solver_constants = (
            polish.PRIMAL_TOLERANCE, polish.DUAL_TOLERANCE, polish.PIVOT_TOLERANCE, polish.ACTIVE_MULTIPLIER,
            polish.GUESS_ROUNDS, polish.ROUNDS, dual_active_set.STEPS, dual_active_set.VIOLATION_TOLERANCE,
            dual_active_set.DEPENDENT_TOLERANCE, dual_active_set.RATE_TOLERANCE)
        #: A working-set answer's rows violated by more than this join the working set.
        self._grow_tolerance = cfg.check_tolerance * 0.1
        #: The staged solves in one compiled call (``_lexicographic``; False: the Python driver,
        #: which ``kernels.lexicographic`` is compared against), its attempts and their names.
        self.compiled_lexicographic = True
        self._lex_attempts = np.zeros((3 * (MAX_LEVEL + 1) + 4, 2), dtype=np.int64)
        self._attempt_names: dict[bytes, tuple[str, ...]] = {}  # ``_lex_attempts[:count]``'s bytes -> names
        # ``kernels.lexicographic``'s arguments from the config (taken when the filter is built).
        self._lex_constants = (self._defers_strict_stage(), cfg.performance_weight, cfg.relaxed_tolerance,
                               cfg.lexicographic_tolerance, cfg.lexicographic_ratio, cfg.lexicographic_passes)
        #: The solvers' ``dual`` argument (``kernels.DUAL_OFF`` / ``DUAL_COLD`` / ``DUAL_WARM``).
        self._dual_mode = _dual_mode(cfg)
        self._working_set_tail = (
            cfg.working_set_rounds, cfg.polish and cfg.polish_guess, self._dual_mode, self._prev_rows,
            self._prev_state, self._prev_lam, *self._solver_constants, self._grow_tolerance, cfg.check_tolerance,
            _NO_GROUPS, self._tally)

    # -- public ----------------------------------------------------------------------------
    def solve(
        self,
        qdot_perf: np.ndarray,
        sphere_positions: np.ndarray,
        sphere_jacobians: np.ndarray,
        sphere_radii: np.ndarray,
        obstacles: SphereObstacles,
        qdot_lo: np.ndarray,
        qdot_hi: np.ndarray,
        dq: np.ndarray | None = None,
        a_max: np.ndarray | float = _A_MAX,
        j_max: np.ndarray | float = _J_MAX,
        v_max: np.ndarray | float = _V_MAX,
    ) -> FilterResult:
        """Filter ``qdot_perf`` for a sphere-only robot model (the paper's form).

        ``dq`` (current joint velocity; None = at rest), ``a_max``, ``j_max`` and ``v_max`` (the
        joints' speed limits) feed the acceleration-aware barrier."""
        t0 = time.perf_counter_ns()
        n = self.n
        P = _finite_array("sphere_positions", sphere_positions, (None, 3))
        m = P.shape[0]
        Js = _finite_array("sphere_jacobians", sphere_jacobians, (m, 3, n))
        R = _finite_array("sphere_radii", sphere_radii, (m,))
        if m and R.min() < 0:
            raise FilterInputError("sphere_radii", "must be >= 0")
        return self._solve(qdot_perf, GeometryState.spheres(P, Js, R), obstacles, qdot_lo, qdot_hi, None, t0,
                           dq, a_max, j_max, v_max)

    def solve_geometry(
        self,
        qdot_perf: np.ndarray,
        geometry: GeometryState,
        obstacles: SphereObstacles,
        qdot_lo: np.ndarray,
        qdot_hi: np.ndarray,
        environment: EnvironmentRows | None = None,
        dq: np.ndarray | None = None,
        a_max: np.ndarray | float = _A_MAX,
        j_max: np.ndarray | float = _J_MAX,
        v_max: np.ndarray | float = _V_MAX,
    ) -> FilterResult:
        """Filter ``qdot_perf`` for any barrier geometry, plus static-obstacle rows.

        ``environment`` rows (``services.safety.environment``) are strict in every stage: a
        cycle infeasible with them ends in the stop stage.
        """
        t0 = time.perf_counter_ns()
        if not isinstance(geometry, GeometryState):
            raise FilterInputError("geometry", "must be a GeometryState")
        m, n = len(geometry), self.n
        a, b, Jc, Jw, R = geometry.a, geometry.b, geometry.Jc, geometry.Jw, geometry.radius
        checked = (
            self.use_kernels
            and _exact(a, (m, 3)) and _exact(b, (m, 3)) and _exact(Jc, (m, 3, n)) and _exact(R, (m,))
            and (geometry.sphere_only or _exact(Jw, (m, 3, n)))
            and kernels.geometry_finite(a, b, Jc, Jc if geometry.sphere_only else Jw, R)
        )
        if not checked:  # the NumPy checks, which name what is wrong
            _finite_array("geometry.a", a, (m, 3))
            _finite_array("geometry.b", b, (m, 3))
            _finite_array("geometry.Jc", Jc, (m, 3, n))
            if not geometry.sphere_only:
                _finite_array("geometry.Jw", Jw, (m, 3, n))
            R = _finite_array("geometry.radius", R, (m,))
            if m and R.min() < 0:
                raise FilterInputError("geometry.radius", "must be >= 0")
        return self._solve(qdot_perf, geometry, obstacles, qdot_lo, qdot_hi, environment, t0, dq, a_max, j_max,
                           v_max)

    def warm_up(self, max_rows: int = 64, max_groups: int = 4) -> None:
        """Pay every first-use cost before the first real cycle (the safety service's start-up).

        A kernel's first call loads it from numba's cache (or compiles it), and a QP shape's
        first solve creates its ProxSuite object: together ~30 ms, then 4-10 ms the first time a
        cycle reaches a lexicographic, secondary or last-resort stage (measured), which would be
        a late command exactly when a person comes near. So: a small point-robot filter runs
        the stages once (fast path; a QP answered by a guess and one by ProxSuite; staged
        solves; a Farkas-proven level 0; secondary; last resort: every kernel, in the argument
        types the filter passes), and this filter creates its QP objects for up to
        ``max_groups`` relaxation groups and ``max_rows`` rows (larger ones are created when
        first needed)."""
        _exercise_kernels(self.config)
        # ``_stage_lp_point``'s solvers, their first solves: the LP kernel as the Python driver
        # calls it (the compiled driver's copy came with ``_exercise_kernels``), and HiGHS.
        if self.use_kernels:
            kernels.stage_lp(np.ones((1, 1)), np.array([0.5]), np.zeros(1, dtype=np.int64), np.ones(1, dtype=bool),
                             np.array([np.inf]), 0, np.zeros(1), np.ones(1), np.zeros(1), self._lp_steps,
                             self.config.check_tolerance, np.empty(2))
        self._stage_lp.solve(np.array([1.0]), np.ones((1, 1)), np.array([0.5]), np.zeros(1), np.ones(1))
        for groups in range(max_groups + 1):
            nv = self.n + groups
            bucket = 4
            while bucket <= max_rows:
                key = (nv, bucket)
                if key not in self._qps:
                    ws = self._ws.get(key)
                    if ws is None:
                        ws = self._ws[key] = _Workspace(nv, bucket)
                    qp = self._qps[key] = self._new_qp(nv, bucket)
                    qp.init(ws.H, ws.g, None, None, ws.C, ws.lower, ws.upper, ws.l_box, ws.u_box,
                            compute_preconditioner=False)
                bucket *= 2

    def cycle_rows(
        self,
        geometry: GeometryState,
        obstacles: SphereObstacles,
        dq: np.ndarray | None = None,
        a_max: np.ndarray | float = _A_MAX,
        j_max: np.ndarray | float = _J_MAX,
        v_max: np.ndarray | float = _V_MAX,
    ) -> tuple[BarrierRows, np.ndarray]:
        """The body rows of one cycle (``C qdot >= lower``, acceleration-aware where configured)
        and the level of each row: exactly what the QP sees (also used by the LP audits)."""
        gamma, aware_obstacle, any_aware, level_of_row = self._row_layout(obstacles.priorities, len(geometry))
        rows = geometry_rows(geometry, obstacles, gamma, self.config.epsilon)
        if any_aware:
            if self.use_kernels:  # one compiled pass, in place; braking_reduction is the reference
                n = rows.C.shape[1]
                kernels.braking(
                    rows.C, rows.lower, rows.normal, obstacles.velocities,
                    _per_joint(0.0, n) if dq is None else np.asarray(dq, dtype=float), _per_joint(a_max, n),
                    _per_joint(j_max, n), _per_joint(v_max, n), float(self.config.braking_fraction),
                    rows.actuated, aware_obstacle, gamma)
            else:
                aware = self._braking_table[level_of_row]
                reduction = braking_reduction(rows, obstacles, dq, a_max, j_max, self.config.braking_fraction, v_max)
                rows.lower = rows.lower + np.where(aware, gamma[rows.obstacle_of_row] * reduction, 0.0)
        return rows, level_of_row

    def _row_layout(self, levels: np.ndarray, parts: int) -> tuple[np.ndarray, np.ndarray, bool, np.ndarray]:
        """``(gamma, aware, any aware, level_of_row)``: each obstacle's gamma and braking flag, and
        each row's level. They depend on the obstacles' levels and the part count only: cached
        per layout (read-only)."""
        key = (levels.tobytes(), levels.shape[0], parts)
        layout = self._row_layouts.get(key)
        if layout is None:
            if len(self._row_layouts) > 256:
                self._row_layouts.clear()
            gamma = self._gamma_table[levels]
            aware_obstacle = self._braking_table[levels]
            level_of_row = np.repeat(levels, parts)
            for arr in (gamma, aware_obstacle, level_of_row):
                arr.setflags(write=False)
            layout = self._row_layouts[key] = (gamma, aware_obstacle, bool(aware_obstacle.any()), level_of_row)
        return layout

    def _environment_layout(self, shape: tuple[int, int], level_of_row: np.ndarray,
                            count: int) -> tuple[np.ndarray, np.ndarray]:
        """The obstacle and the level of each row when ``count`` static rows follow the ``(k, m)``
        body rows (obstacle -1, level ``ENVIRONMENT_LEVEL``): cached per layout, read-only like
        the body layout's (so the kernels that take ``level_of_row`` see one type)."""
        key = (shape, level_of_row.tobytes(), count)
        layout = self._env_layouts.get(key)
        if layout is None:
            if len(self._env_layouts) > 256:
                self._env_layouts.clear()
            owners = np.concatenate([_obstacle_of_row(*shape), np.full(count, -1)])
            levels = np.concatenate([level_of_row, np.full(count, ENVIRONMENT_LEVEL)])
            owners.setflags(write=False)
            levels.setflags(write=False)
            layout = self._env_layouts[key] = (owners, levels)
        return layout

    def _solve(self, qdot_perf, geometry: GeometryState, obstacles, qdot_lo, qdot_hi, environment, t0: int,
               dq=None, a_max=_A_MAX, j_max=_J_MAX, v_max=_V_MAX) -> FilterResult:
        n = self.n
        if (self.use_kernels and _exact(qdot_perf, (n,)) and _exact(qdot_lo, (n,)) and _exact(qdot_hi, (n,))
                and kernels.vectors_ok(qdot_perf, qdot_lo, qdot_hi)):
            lo, hi = qdot_lo, qdot_hi
        else:  # the NumPy checks, which name what is wrong
            qdot_perf = _finite_array("qdot_perf", qdot_perf, (n,))
            lo = _finite_array("qdot_lo", qdot_lo, (n,))
            hi = _finite_array("qdot_hi", qdot_hi, (n,))
            if (lo > hi).any():
                raise FilterInputError("qdot_lo", "must be <= qdot_hi")
        if not isinstance(obstacles, SphereObstacles):
            raise FilterInputError("obstacles", "must be a SphereObstacles")
        if dq is not None:
            dq = _finite_array("dq", dq, (n,))

        rows, level_of_row = self.cycle_rows(geometry, obstacles, dq, a_max, j_max, v_max)
        if environment is not None and environment.lower.size:
            # Static obstacles: appended after the body rows, level ENVIRONMENT_LEVEL (strict).
            obstacle_of_row, level_of_row = self._environment_layout(rows.h.shape, level_of_row,
                                                                     environment.lower.size)
            rows = BarrierRows(
                C=np.vstack([rows.C, environment.C]),
                lower=np.concatenate([rows.lower, environment.lower]),
                h=rows.h,
                distance=rows.distance,
                normal=rows.normal,
                obstacle_of_row=obstacle_of_row,
                actuated=np.concatenate([rows.actuated, environment.actuated]),
            )
        # Rows no joint velocity changes never enter the QP (a violated one would only make every
        # stage infeasible); counted so the status can say so. Fast path: the clipped
        # performance command already satisfies every row.
        if self.use_kernels:  # one compiled pass
            q_clip = np.empty(n)
            working = np.empty(rows.lower.shape[0], dtype=bool)
            unactuated, violated = kernels.fast_check(rows.C, rows.lower, rows.actuated, qdot_perf, lo, hi, q_clip,
                                                      working)
        else:
            unactuated = 0
            if not rows.actuated.all():
                fixed = ~rows.actuated
                unactuated = int((rows.lower[fixed] > 0).sum())
                rows.lower = np.where(fixed, -np.inf, rows.lower)
            q_clip = np.minimum(np.maximum(qdot_perf, lo), hi)  # np.clip, without its overhead
            working = rows.C @ q_clip < rows.lower
            violated = bool(working.any())
        return self._after_fast_check(rows, level_of_row, working, q_clip, unactuated, violated, qdot_perf, lo, hi,
                                      obstacles, environment, t0)

    def _after_fast_check(self, rows: BarrierRows, level_of_row: np.ndarray, working: np.ndarray,
                          q_clip: np.ndarray, unactuated: int, violated: bool, qdot_perf: np.ndarray,
                          lo: np.ndarray, hi: np.ndarray, obstacles: SphereObstacles,
                          environment: EnvironmentRows | None, t0: int) -> FilterResult:
        """The cycle from its fast check on (``_solve``, and ``services.safety.fused`` with the
        same rows from one compiled call): the fast path's result, or the stages."""
        n = self.n
        levels = obstacles.priorities
        if not violated:
            # Every row holds (C q >= lower): no relaxation used at any level.
            return self._finish(self._result(q_clip, "ok", "fast", rows, level_of_row, 0, 0, t0, ["fast"],
                                             all_hold=True),
                                environment, unactuated)

        # The cycle's QP bookkeeping (the fast path above poses no QP and reports none).
        self._prev_rows[0] = -1  # no QP solved yet in this cycle
        self._viol_of = _NO_VIOLATIONS
        self._qp_count[0] = self._qp_count[1] = self._qp_count[2] = 0
        self._tally.fill(0)
        attempts: list[str] = []
        iterations = 0
        qp_ns = 0
        imminent = -1
        stages = self._stages(rows, levels, level_of_row, obstacles)
        skip_primary = False
        if self.config.mode == "lexicographic":
            lex = self._lexicographic(rows, level_of_row, working, qdot_perf, lo, hi, attempts, levels)
            iterations, qp_ns = lex[3], lex[4]
            if lex[0] is not None:
                qdot, stage, status = lex[0], lex[1], lex[2]
                res = self._result(qdot, status, stage, rows, level_of_row, iterations, qp_ns, t0, attempts)
                return self._finish(res, environment, unactuated)
            # The staged solve failed at its first level: the hcbf chain (its weighted primary
            # first: the staged answer is lost, which status degraded says), without the primary
            # when it is known to fail as well.
            skip_primary = lex[5]
        for problem in stages:
            if skip_primary and problem.stage == "primary":
                attempts.append("primary:skipped")
                continue
            qdot, solved, iters, ns = self._solve_working_set(problem, rows, working, qdot_perf, lo, hi)
            iterations += iters
            qp_ns += ns
            if solved:
                imminent = problem.imminent
                attempts.append(f"{problem.stage}:solved")
                status = self._status(problem.stage, rows, level_of_row, qdot)
                if self.config.mode == "lexicographic" and problem.stage == "primary":
                    status = "degraded"
                res = self._result(qdot, status, problem.stage, rows, level_of_row, iterations, qp_ns, t0, attempts)
                res.imminent = imminent
                return self._finish(res, environment, unactuated)
            attempts.append(f"{problem.stage}:not-solved")
        # Nothing solved: controlled stop (the admissible velocity closest to rest).
        qdot = np.clip(np.zeros(n), lo, hi)
        attempts.append("stop")
        res = self._result(qdot, "infeasible", "stop", rows, level_of_row, iterations, qp_ns, t0, attempts)
        res.imminent = imminent
        return self._finish(res, environment, unactuated)

    def _finish(self, res: FilterResult, environment: EnvironmentRows | None, unactuated: int) -> FilterResult:
        res.unactuated_violations = unactuated
        if environment is not None and environment.h.size:
            if self.use_kernels and environment.obstacle_of_row.dtype == np.int64:  # one compiled pass
                owners, lowest = kernels.min_per_owner(np.ascontiguousarray(environment.h, dtype=float),
                                                       np.ascontiguousarray(environment.obstacle_of_row))
                res.environment_h = dict(zip(owners.tolist(), lowest.tolist()))
            else:
                res.environment_h = {
                    int(i): float(environment.h[environment.obstacle_of_row == i].min())
                    for i in np.unique(environment.obstacle_of_row).tolist()
                }
        return res

    # -- lexicographic -----------------------------------------------------------------------
    def _lexicographic(self, rows: BarrierRows, level_of_row: np.ndarray, working: np.ndarray,
                       qdot_perf: np.ndarray, lo: np.ndarray, hi: np.ndarray, attempts: list[str],
                       levels: np.ndarray):
        """The staged solves of ``lexicographic`` mode (module doc), as ``_lexicographic_python``
        returns them: by ``kernels.lexicographic`` in one compiled call while no stage needs
        ProxSuite or HiGHS's LP point (the bench's states: every one), else by
        the Python driver (the reference, also the NumPy path's), from the same state."""
        tail = self._working_set_tail
        # Without the guesses and the dual method every stage needs ProxSuite: straight to Python.
        if self.use_kernels and self.compiled_lexicographic and (tail[1] or tail[2]):
            out = np.empty(self.n)
            body = rows.h.size
            outcome, stage, degraded, same_strict, proven, polished, count, worst = kernels.lexicographic(
                rows.C, rows.lower, level_of_row, working, qdot_perf, lo, hi, levels, body, *self._lex_constants,
                self._lp_steps, self._cap_table, self._beta_table, self._last_polished, *tail, out, self._per_level,
                self._lex_attempts)
            if outcome != kernels.LEX_PYTHON:
                self._proven_infeasible = proven
                self._last_polished = polished
                self._pairs_tested = False
                tried = self._lex_attempts[:count]
                key = tried.tobytes()
                names = self._attempt_names.get(key)
                if names is None:  # a sequence of attempts not seen yet (a few dozen in all)
                    if len(self._attempt_names) > 1024:
                        self._attempt_names.clear()
                    names = self._attempt_names[key] = tuple(
                        kernels.LEX_ATTEMPTS[kind].format(level) for kind, level in tried.tolist())
                attempts.extend(names)
                if outcome == kernels.LEX_NONE:
                    return None, "", "", 0, 0, same_strict
                name = kernels.LEX_STAGES[stage]
                # The answer's violations came with it (``_violations``'s, cached for ``_result``).
                answer = (worst, self._deltas(level_of_row, body, rows.h.shape[1]))
                self._viol_of = (out, answer)
                status = "degraded" if degraded else self._status(name, rows, level_of_row, out)
                return out, name, status, 0, 0, False
        return self._lexicographic_python(rows, level_of_row, working, qdot_perf, lo, hi, attempts, levels)

    def _defers_strict_stage(self) -> bool:
        """Whether stage 0's ProxSuite solve is deferred (module doc): only with the guesses,
        which give it a first try without ProxSuite. One rule for both drivers."""
        cfg = self.config
        return bool(cfg.lexicographic_defer and cfg.polish and cfg.polish_guess)

    def _lexicographic_python(self, rows: BarrierRows, level_of_row: np.ndarray, working: np.ndarray,
                              qdot_perf: np.ndarray, lo: np.ndarray, hi: np.ndarray, attempts: list[str],
                              levels: np.ndarray):
        """The staged solves of ``lexicographic`` mode (module doc): the Python driver.

        Returns ``(qdot, stage, status, iterations, qp_ns, same_strict)``; ``qdot`` is None when
        the first relaxed stage fails (level 0 infeasible), and the caller runs the fallback chain.
        ``same_strict`` then says that the weighted primary would fail too: there is no relaxed
        level (it is the strict stage already tried), or the first relaxed stage's strict rows
        (environment and level 0: the weighted primary's) were proven infeasible."""
        cfg = self.config
        pair = self._strict_problems.get(level_of_row.shape[0])
        if pair is None:  # every row strict (Eq. 14): one per row count, never written to
            if len(self._strict_problems) > 64:
                self._strict_problems.clear()
            groups = np.full(level_of_row.shape, -1)
            full = _Problem("primary", groups, np.zeros(0), np.zeros(0))
            pair = self._strict_problems[level_of_row.shape[0]] = (replace(full, guess_only=True), full)
        first_try, strict = pair
        # Stage 0 first (the common case: it solves, and nothing below is needed). Its ProxSuite
        # solve is deferred (module doc): most strict stages the guesses do not answer are
        # infeasible, which the first relaxed stage usually proves on its way.
        defer = self._defers_strict_stage()
        qdot, solved, iterations, qp_ns = self._solve_working_set(first_try if defer else strict, rows, working,
                                                                  qdot_perf, lo, hi)
        if solved:
            attempts.append("primary:solved")
            return qdot, "primary", self._status("primary", rows, level_of_row, qdot), iterations, qp_ns, False
        deferred = defer and not self._proven_infeasible

        def strict_solve():
            """The deferred ProxSuite solve of the strict stage: the cycle's result if it solves,
            else None."""
            nonlocal iterations, qp_ns, deferred
            deferred = False
            answer, ok, iters, ns = self._solve_working_set(strict, rows, working, qdot_perf, lo, hi)
            iterations += iters
            qp_ns += ns
            attempts.append("primary:solved" if ok else "primary:not-solved")
            if not ok:
                return None
            return answer, "primary", self._status("primary", rows, level_of_row, answer), iterations, qp_ns, False

        use_kernels = self.use_kernels
        if not use_kernels:  # the NumPy reference's masks (the kernels test these themselves)
            active_rows = rows.lower > -np.inf  # unactuated rows never constrain
            shifted = level_of_row + 1  # table index of each row's level (problem_for)

        def violation(qdot: np.ndarray, level: int) -> float:
            if use_kernels:
                return float(kernels.level_violation(rows.C, rows.lower, level_of_row, level, qdot))
            sel = (level_of_row == level) & active_rows
            if not sel.any():
                return 0.0
            return float(max(0.0, (rows.lower[sel] - rows.C[sel] @ qdot).max()))

        def run(problem: _Problem, refine: int | None = None):
            nonlocal iterations, qp_ns
            qdot, solved, iters, ns = self._solve_working_set(problem, rows, working, qdot_perf, lo, hi)
            iterations += iters
            qp_ns += ns
            if not solved or refine is None:
                return qdot, solved
            # Re-centred passes sharpen delta_k* (module doc) until a lower bound certifies it
            # within tolerance. An answer that already keeps level ``refine`` fixes it at 0
            # (strict) whatever the excess, so it needs none.
            v = violation(qdot, refine)
            certified = False
            for _ in range(cfg.lexicographic_passes - 1):
                if v <= cfg.relaxed_tolerance or v - self._stage_lower_bound(problem, rows, lo, hi) <= tol(v):
                    certified = True
                    break
                again, ok, iters, ns = self._solve_working_set(problem, rows, working, qdot, lo, hi)
                iterations += iters
                qp_ns += ns
                if not ok:
                    break
                qdot = again
                v = violation(qdot, refine)
            if not certified and v > cfg.relaxed_tolerance and \
                    v - self._stage_lower_bound(problem, rows, lo, hi) > tol(v):
                # Still not certified (the passes converge slowly near degenerate optima): one
                # more pass, centred at the stage's exact LP optimum (``_stage_lp_point``).
                q_lp = self._stage_lp_point(problem, rows, lo, hi, qdot)
                if q_lp is not None:
                    again, ok, iters, ns = self._solve_working_set(problem, rows, working, q_lp, lo, hi)
                    iterations += iters
                    qp_ns += ns
                    if ok and violation(again, refine) < v:
                        qdot = again
                        attempts.append(f"{problem.stage}:lp")
            return qdot, solved

        attempts.append("primary:deferred" if deferred else "primary:not-solved")
        level_bytes = levels.tobytes()
        relaxed_levels = self._relaxed_levels.get(level_bytes)
        if relaxed_levels is None:
            if len(self._relaxed_levels) > 256:
                self._relaxed_levels.clear()
            relaxed_levels = self._relaxed_levels[level_bytes] = sorted({int(lv) for lv in levels.tolist() if lv > 0})
        if not relaxed_levels or not rows.h.size:
            if deferred and (result := strict_solve()) is not None:
                return result
            return None, "", "", iterations, qp_ns, True
        layout_key = (level_bytes, level_of_row.shape[0], rows.h.shape[1])
        fixed: dict[int, float] = {}  # level -> delta* (its optimum given the levels above)
        best: np.ndarray | None = None
        partial = degraded = False
        reg = 1.0
        top = reg * cfg.lexicographic_ratio

        def tol(delta: float) -> float:
            return cfg.lexicographic_tolerance + 1e-3 * delta

        def problem_for(stage: str, levels_in: list[int], caps: dict[int, float], weights: dict[int, float],
                        perf: float, staged: bool, farkas: bool = False) -> _Problem:
            # A level fixed at 0 (kept) stays strict; the others get their relaxation variable.
            kept = [lv for lv in levels_in if lv in fixed and fixed[lv] == 0.0]
            relaxed = [lv for lv in levels_in if lv not in kept]
            # The problem but its caps (the fixed levels' optima) depends on the cycle's layout and
            # the stage's levels only: cached (no kernel writes to it), posed with this cycle's caps.
            wkey = tuple(weights[lv] for lv in relaxed)
            skey = (layout_key, tuple(levels_in), tuple(relaxed), wkey, stage, perf, staged, farkas)
            template = self._stage_layouts.get(skey)
            if template is None:
                if use_kernels:
                    groups = np.empty(level_of_row.shape[0], dtype=np.int64)
                    active = np.empty(level_of_row.shape[0], dtype=bool)
                    kernels.stage_layout(level_of_row, np.array(relaxed, dtype=np.int64),
                                         np.array(levels_in, dtype=np.int64), groups, active)
                else:
                    # Tables indexed by level + 1 (the environment, -1, at 0): strict, taking part.
                    lut = np.full(MAX_LEVEL + 2, -1)
                    lut[[lv + 1 for lv in relaxed]] = np.arange(len(relaxed))
                    groups = lut[shifted]  # level 0 and the environment: strict
                    takes_part = np.zeros(MAX_LEVEL + 2, dtype=bool)
                    takes_part[[0, 1, *(lv + 1 for lv in levels_in)]] = True
                    active = takes_part[shifted]
                template = _Problem(stage, groups, np.array(wkey, dtype=float), np.full(len(relaxed), np.inf),
                                    active=active, performance_weight=perf, staged=staged, farkas=farkas,
                                    stage_group=len(relaxed) - 1 if staged else -1)
                if len(self._stage_layouts) > 256:
                    self._stage_layouts.clear()
                self._stage_layouts[skey] = template
            return template.with_caps(np.array([caps[lv] for lv in relaxed]))

        for k in relaxed_levels:
            if best is not None and violation(best, k) <= cfg.relaxed_tolerance:
                fixed[k] = 0.0  # the answer so far already keeps level k: it stays strict
                attempts.append(f"lex{k}:kept")
                continue
            levels_in = [*fixed, k]
            caps = {lv: d + tol(d) for lv, d in fixed.items()}
            weights = {lv: reg for lv in fixed}
            weights[k] = top
            cap_k = float(self._cap_table[k])
            caps[k] = cap_k
            first = best is None  # the first relaxed stage: its strict rows are the weighted primary's
            problem = problem_for(f"lex{k}", levels_in, caps, weights, reg, staged=True, farkas=first)
            qdot, solved = run(problem, refine=k)
            if not solved and np.isfinite(cap_k):
                attempts.append(f"lex{k}:cap-infeasible")
                caps[k] = np.inf
                problem = problem_for(f"lex{k}", levels_in, caps, weights, reg, staged=True, farkas=first)
                qdot, solved = run(problem, refine=k)
                degraded = degraded or solved
            if not solved:
                attempts.append(f"lex{k}:not-solved")
                proven = self._proven_infeasible  # this stage's strict rows: the strict stage's too
                if deferred and not proven and (result := strict_solve()) is not None:
                    return result
                if best is None:
                    return None, "", "", iterations, qp_ns, proven
                partial = True
                break
            attempts.append(f"lex{k}:solved")
            best = qdot
            v = violation(qdot, k)
            fixed[k] = v if v > cfg.relaxed_tolerance else 0.0
            if deferred and v > cfg.relaxed_tolerance and \
                    self._stage_lower_bound(problem, rows, lo, hi) > cfg.relaxed_tolerance:
                # Every velocity of the box that keeps the stage's strict rows breaks a row of
                # level k (weak duality): the strict stage is infeasible, its solve not needed.
                deferred = False
        if deferred and (result := strict_solve()) is not None:
            # Every level kept or none proven broken: the strict stage may succeed after all.
            return result
        if not partial:
            levels_in = list(fixed)
            caps = {lv: d + tol(d) for lv, d in fixed.items()}
            weights = {lv: float(self._beta_table[lv]) for lv in fixed}
            qdot, solved = run(problem_for("tracking", levels_in, caps, weights, cfg.performance_weight, staged=False))
            if solved:
                attempts.append("tracking:solved")
                best = qdot
            else:
                attempts.append("tracking:not-solved")
                partial = True
        assert best is not None
        if partial or degraded:
            return best, "lexicographic_partial" if partial else "lexicographic", "degraded", iterations, qp_ns, False
        return best, "lexicographic", self._status("lexicographic", rows, level_of_row, best), iterations, qp_ns, False

    # -- stages ----------------------------------------------------------------------------
    def _stages(self, rows: BarrierRows, levels: np.ndarray, level_of_row: np.ndarray, obstacles: SphereObstacles):
        """Yield the problems of the fallback chain, built lazily (most cycles need one).

        The primary and last-resort problems depend only on the cycle's layout (the obstacles'
        levels and the row count), so they are cached per layout; the secondary depends on
        the rows (its imminent obstacle) and is built when it is reached."""
        cfg = self.config
        key = (levels.tobytes(), level_of_row.shape[0])
        layout = self._layouts.get(key)
        if layout is None:
            if len(self._layouts) > 256:
                self._layouts.clear()
            layout = self._layouts[key] = self._layout(levels, level_of_row)
        primary, last_resort, groups, weights, n_relaxed, has_caps, top = layout
        yield primary
        if cfg.mode == "cbf":
            yield last_resort
            return

        # Secondary: the most imminent level-0 obstacle stays strict; other level-0 obstacles
        # are relaxed (one shared delta, heavy weight); lower levels lose their caps.
        if len(top) > 1 or (len(top) >= 1 and has_caps):
            imminent = (int(kernels.most_imminent(rows.h, rows.normal, obstacles.velocities, top))
                        if self.use_kernels else self._most_imminent(rows, obstacles, top))
            # The problem depends on the layout and the imminent obstacle only: cached (no kernel
            # writes to it).
            skey = (key, rows.h.shape[1], imminent)
            secondary = self._secondaries.get(skey)
            if secondary is None:
                if len(self._secondaries) > 256:
                    self._secondaries.clear()
                sec_groups = groups.copy()
                others = (level_of_row == 0) & (rows.obstacle_of_row != imminent)
                sec_groups[others] = n_relaxed
                secondary = self._secondaries[skey] = _Problem(
                    "secondary",
                    sec_groups,
                    np.append(weights, cfg.fallback_top_weight),
                    np.full(n_relaxed + 1, np.inf),
                    imminent,
                )
            yield secondary
        yield last_resort

    def _layout(self, levels: np.ndarray, level_of_row: np.ndarray):
        """The primary and last-resort problems of a layout (see ``_stages``), and what the
        secondary needs: ``(primary, last_resort, its groups, its weights, #groups, any cap,
        the level-0 obstacles)``."""
        cfg = self.config
        present = sorted(set(levels.tolist()))
        inf = np.inf
        env = level_of_row == ENVIRONMENT_LEVEL  # static obstacles: strict in every stage
        body_level = np.where(env, 0, level_of_row)
        if cfg.mode == "cbf":
            primary = _Problem("primary", np.full(level_of_row.shape, -1), np.zeros(0), np.zeros(0))
            # Priority-blind best effort: one delta shared by every body row.
            last_resort = _Problem(
                "last_resort", np.where(env, -1, 0), np.array([cfg.fallback_top_weight]), np.array([inf])
            )
            return primary, last_resort, primary.group_of_row, primary.group_weight, 0, False, np.zeros(0, np.int64)

        relaxed_levels = [lv for lv in present if lv > 0]
        lut = np.full(MAX_LEVEL + 1, -1)
        lut[relaxed_levels] = np.arange(len(relaxed_levels))
        groups = np.where(env, -1, lut[body_level])
        weights = self._beta_table[relaxed_levels]
        caps = self._cap_table[relaxed_levels]
        primary = _Problem("primary", groups, weights, caps)

        # Last resort: every level relaxed, weights strictly decreasing with priority.
        lr_weights = []
        w = cfg.fallback_top_weight
        for lv in present:
            w = w if not lr_weights else min(cfg.beta_of(lv), lr_weights[-1] / cfg.fallback_level_ratio)
            lr_weights.append(w)
        lut = np.full(MAX_LEVEL + 1, -1)
        lut[present] = np.arange(len(present))
        last_resort = _Problem(
            "last_resort",
            np.where(env, -1, lut[body_level]),
            np.array(lr_weights),
            np.full(len(present), inf),
        )
        return (primary, last_resort, groups, weights, len(relaxed_levels), bool(np.isfinite(caps).any()),
                np.flatnonzero(levels == 0))

    @staticmethod
    def _most_imminent(rows: BarrierRows, obstacles: SphereObstacles, candidates: np.ndarray) -> int:
        """Index of the candidate obstacle with the smallest time to contact (robot at rest);
        ties by the smallest h, then the lowest index. (``kernels.most_imminent`` with
        ``use_kernels``: this is its reference.)"""
        h = rows.h[candidates]  # (c, m)
        closing = np.matmul(rows.normal[candidates], obstacles.velocities[candidates][:, :, None])[:, :, 0]
        ttc = np.full(h.shape, np.inf)
        approaching = closing > 1e-9
        ttc[approaching] = h[approaching] / closing[approaching]
        ttc[h <= 0] = 0.0
        keys = list(zip(ttc.min(axis=1).tolist(), h.min(axis=1).tolist()))
        return int(candidates[min(range(len(keys)), key=keys.__getitem__)])

    # -- QP ------------------------------------------------------------------------------
    def _solve_working_set(
        self,
        problem: _Problem,
        rows: BarrierRows,
        working: np.ndarray,
        qdot_perf: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> tuple[np.ndarray, bool, int, int]:
        """Solve ``problem`` over a growing working set of rows (exact constraint generation).

        Start with the rows the clipped performance command violates; solve; add every row the
        answer violates; repeat. An answer that satisfies *all* rows solves the full problem (it
        is optimal for a relaxation of it and feasible for it), and an infeasible working set
        proves the full problem infeasible. ``working`` is updated in place so the next fallback
        stage starts from what this one learnt. Far rows, the vast majority with hundreds of
        body spheres, never enter the QP.

        A stage that cannot succeed is not solved: a strict row whose largest value over the
        box, ``reach_i = max C_i qdot``, is below ``lower_i - check_tolerance`` is broken by
        every velocity of the box beyond the check tolerance, so no answer of the stage could
        pass the strict-row test below (the stage fails exactly as its QPs would, without their
        iteration-capped solves: the common cause of a fallback, e.g. an obstacle inside the
        margin that the box cannot leave fast enough).
        """
        n = self.n
        cfg = self.config
        group_of_row = problem.group_of_row
        active = problem.active
        use_kernels = self.use_kernels
        self._proven_infeasible = False  # set when this stage's strict rows are proven infeasible
        self._pairs_tested = False  # the pairwise test runs before the stage's first ProxSuite call
        # A strict row that no velocity in the box satisfies (by more than the check tolerance)
        # fails every answer of this stage: no QP is tried (row-wise Farkas).
        rounds = cfg.working_set_rounds
        tried = False
        if use_kernels:
            # The reach test and every round the guesses or the dual method answer, in one call;
            # the loop below takes over (from the same round and working set) only for ProxSuite.
            active_mask = self._all_rows(rows.lower.shape[0]) if active is None else active
            qdot = np.empty(n)
            perf = cfg.performance_weight if problem.performance_weight is None else problem.performance_weight
            code, done = kernels.working_set(rows.C, rows.lower, group_of_row, active_mask, working, problem.group_weight,
                                             problem.group_cap, perf, qdot_perf, lo, hi, *self._working_set_tail, qdot)
            if code == _WS_OUT_OF_REACH:
                self._proven_infeasible = True
                return self._no_answer, False, 0, 0
            if code != _WS_PROXSUITE:
                self._last_polished = code not in (_WS_STRICT_INFEASIBLE, _WS_INFEASIBLE)
                if code == _WS_SOLVED or code == _WS_STRICT_BROKEN:
                    return qdot, code == _WS_SOLVED, 0, 0
                if code == _WS_STRICT_INFEASIBLE:
                    self._proven_infeasible = True
                return self._no_answer, False, 0, 0
            rounds -= done
            tried = True  # this round's guesses and dual method: already tried in the kernel
        tol = self._grow_tolerance
        iterations = 0
        qp_ns = 0
        relaxed = None if use_kernels else group_of_row >= 0  # the kernels test it themselves
        if not use_kernels:
            reach_rows = rows.C @ (0.5 * (lo + hi)) + np.abs(rows.C) @ (0.5 * (hi - lo))
            strict = ~relaxed if active is None else ~relaxed & active
            if (strict & (reach_rows < rows.lower - cfg.check_tolerance)).any():
                self._proven_infeasible = True
                return self._no_answer, False, 0, 0
        for _ in range(rounds):
            idx = (working if active is None else working & active).nonzero()[0]  # 1-D: flatnonzero's ravel not needed
            x, solved, iters, ns = self._solve_qp(problem, rows, idx, qdot_perf, lo, hi, shortcuts=not tried)
            tried = False
            iterations += iters
            qp_ns += ns
            if not solved:
                # An unconverged iterate that nevertheless satisfies every row of the full
                # problem (strict rows exactly, relaxed rows with its own deltas within their
                # caps) is a feasible point of this stage: safer to use than the next fallback,
                # which would relax more (seen: slow convergence past the iteration cap on
                # problems an LP shows strictly feasible).
                if x.shape == (n + problem.group_weight.size,) and np.isfinite(x).all():
                    qdot = np.clip(x[:n], lo, hi)
                    delta = np.clip(x[n:], 0.0, problem.group_cap)
                    slack = rows.C @ qdot - rows.lower
                    relaxed = group_of_row >= 0
                    if delta.size:
                        slack[relaxed] += delta[group_of_row[relaxed]]
                    if active is not None:
                        slack = slack[active]
                    if slack.size and slack.min() >= -cfg.check_tolerance:
                        return qdot, True, iterations, qp_ns
                return x[:n], False, iterations, qp_ns
            if use_kernels:
                grew, strict_min = kernels.check_answer(x, rows.C, rows.lower, group_of_row, active_mask, working,
                                                        lo, hi, tol, qdot)
                if not grew:
                    # Strict rows must hold (ProxSuite's tolerance applies to the scaled problem).
                    return qdot, bool(strict_min >= -cfg.check_tolerance), iterations, qp_ns
                continue
            qdot = np.clip(x[:n], lo, hi)  # removes solver-tolerance excursions from the box
            slack = rows.C @ qdot - rows.lower
            if problem.group_weight.size:
                slack[relaxed] += x[n + group_of_row[relaxed]]
            violated = slack < -tol
            if active is not None:
                violated &= active
            if not (violated & ~working).any():
                # Strict rows must hold (ProxSuite's tolerance applies to the scaled problem).
                strict = ~relaxed if active is None else ~relaxed & active
                strict_ok = not strict.any() or slack[strict].min() >= -cfg.check_tolerance
                return qdot, bool(strict_ok), iterations, qp_ns
            working |= violated
        return self._no_answer, False, iterations, qp_ns

    def _all_rows(self, count: int) -> np.ndarray:
        """An all-True mask of ``count`` rows (cached: the kernels take a mask; writable, the
        type of the masks ``kernels.lexicographic`` builds, and no kernel writes to it)."""
        mask = self._ones.get(count)
        if mask is None:
            if len(self._ones) > 64:
                self._ones.clear()
            mask = self._ones[count] = np.ones(count, dtype=bool)
        return mask

    def _solve_qp(
        self,
        problem: _Problem,
        rows: BarrierRows,
        idx: np.ndarray,
        qdot_perf: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
        shortcuts: bool = True,
    ) -> tuple[np.ndarray, bool, int, int]:
        """One ProxSuite solve over the rows ``idx``, padded to a power-of-two row count.

        With ``shortcuts`` (the default), the guessed active sets and the dual active-set method
        are tried first; ``False`` when ``kernels.working_set`` has just tried them on this QP.
        With ``dual_warm_start``, the dual method's warm start from the cycle's last polished set
        (if any) comes before them (``kernels.answer_qp``'s order).

        The QP is handed to ProxSuite already well scaled, so its (costly, ~50 us) Ruiz
        equilibration is skipped: dividing the cost by ``w_perf`` and substituting
        ``delta_g = c_g delta'_g`` with ``c_g = sqrt(w_perf / beta_g)`` turns the Hessian into
        ``2 I``; every row is then divided by its norm. The answer is mapped back
        (``delta = c delta'``). Padding rows are ``-inf <= 0 <= inf`` (inactive), so a handful
        of QP objects (one per variable count and row bucket) are created once and then only
        updated.
        """
        cfg = self.config
        n = self.n
        weights = problem.group_weight
        n_groups = weights.size
        nv = n + n_groups
        k = len(idx)
        bucket = max(4, 1 << int(k - 1).bit_length())
        key = (nv, bucket)
        ws = self._ws.get(key)
        if ws is None:
            ws = self._ws[key] = _Workspace(nv, bucket)
        C, lower, g, l_box, u_box = ws.C, ws.lower, ws.g, ws.l_box, ws.u_box
        perf = cfg.performance_weight if problem.performance_weight is None else problem.performance_weight
        counts = self._qp_count
        counts[0] += 1
        self._last_polished = False
        guess = shortcuts and cfg.polish and cfg.polish_guess
        mode = self._dual_mode if shortcuts else kernels.DUAL_OFF
        dual = mode != kernels.DUAL_OFF
        warm = mode == kernels.DUAL_WARM and self._prev_rows[0] >= 0
        # Fill the preallocated padded problem in place (rows past k are padding: 0, -inf), then
        # the guesses, then the dual active-set method; ProxSuite below only if none answers.
        if self.use_kernels:  # the fill, the guesses and the dual method in one compiled call
            c = ws.c
            x = np.empty(nv)
            code = kernels.answer_qp(rows.C, rows.lower, idx, problem.group_of_row, weights, problem.group_cap, perf,
                                     qdot_perf, lo, hi, C, lower, g, l_box, u_box, c, ws.k, guess, mode,
                                     self._prev_rows, self._prev_state, self._prev_lam, *self._solver_constants,
                                     cfg.check_tolerance, _NO_GROUPS, ws.z, x,
                                     ws.act_rows, ws.act_state, ws.act_lam)
            ws.k = k
        else:
            c = np.sqrt(perf / weights)
            np.divide(problem.group_cap, c, out=u_box[n:])
            Ck = rows.C[idx]
            sq = (Ck * Ck).sum(axis=1)
            if n_groups:
                groups = problem.group_of_row[idx]
                sel = np.flatnonzero(groups >= 0)
                gsel = groups[sel]
                cg = c[gsel]
                sq[sel] += cg * cg
            norms = np.sqrt(sq)
            norms[norms < 1e-12] = 1.0
            np.divide(Ck, norms[:, None], out=C[:k, :n])
            np.divide(rows.lower[idx], norms, out=lower[:k])
            if n_groups:
                C[:k, n:] = 0.0
                C[sel, n + gsel] = cg / norms[sel]
            if ws.k > k:
                C[k : ws.k] = 0.0
                lower[k : ws.k] = -np.inf
            np.multiply(qdot_perf, -2.0, out=g[:n])
            l_box[:n] = lo
            u_box[:n] = hi
            ws.k = k
            code, x = 0, None
            if warm:
                code, x = self._dual(ws, k, idx, problem, rows, lo, hi, c, warm=True)
                code = code + 1 if code else 0  # the kernel's codes
            if not code and guess:
                x = self._guessed(ws, k, idx)
                code = 0 if x is None else _GUESSED
            if not code and dual:
                code, x = self._dual(ws, k, idx, problem, rows, lo, hi, c)
                code = code + 1 if code else 0
            if code in (_GUESSED, _DUAL_SOLVED) and n_groups:
                x[n:] *= c[:n_groups]
        if code:  # answered without ProxSuite: the exact optimum, or a proof of infeasibility
            if code == _GUESSED:
                counts[1] += 1
            else:
                counts[2] += 1
            if code <= _DUAL_SOLVED:
                self._last_polished = True
                return x, True, 0, 0
            if code == _DUAL_STRICT_INFEASIBLE:  # the proof uses strict rows only
                self._proven_infeasible = True
            return np.full(nv, np.nan), False, 0, 0
        if not self._pairs_tested:
            # Before the stage's first ProxSuite solve (the guesses failed): two strict rows no
            # velocity of the box satisfies together end the stage (``services.safety.reach``).
            self._pairs_tested = True
            active = self._all_rows(rows.lower.shape[0]) if problem.active is None else problem.active
            if (kernels.pair_out_of_reach(rows.C, rows.lower, problem.group_of_row, active, lo, hi,
                                          cfg.check_tolerance, reach.PAIR_LIMIT) if self.use_kernels else
                    reach.pair_out_of_reach(rows.C, rows.lower, problem.group_of_row, active, lo, hi,
                                            cfg.check_tolerance)):
                self._proven_infeasible = True
                return np.full(nv, np.nan), False, 0, 0
        if problem.guess_only:
            return np.full(nv, np.nan), False, 0, 0

        # The last resort is feasible by construction, so a larger cap there only costs time
        # on the rare problems that converge slowly (seen: 72 outer iterations), instead of
        # ending in a stop.
        # The lexicographic stages weigh one level 1e6 x its regulariser: the same conditioning
        # makes ProxSuite's ALM take more outer iterations (seen: 69), so they get the same cap.
        stage = problem.stage
        long = problem.staged or stage == "last_resort"
        max_iter = cfg.max_iter * (4 if long else 1)
        # The probe (FilterConfig.probe_iter, and the Farkas test) only where infeasibility is
        # the common way to fail: the primary and secondary stages. The last resort (feasible
        # by construction) and the lexicographic stages (after a solved stage) get neither.
        probed = (problem.farkas or stage in ("primary", "secondary")) and cfg.probe_iter < max_iter
        # The solve runs in segments (cumulative outer-iteration caps), each continuing from the
        # previous iterate: after each, an exactly checked answer from the active set the
        # multipliers show ends the solve (polish); in the probed stages a Farkas certificate
        # from the multipliers may end it as infeasible.
        caps = {cfg.probe_iter, max_iter} if probed else {max_iter}
        if cfg.polish:  # polish after polish_iter, then after every doubling of it
            cap = cfg.polish_iter
            while cap < max_iter:
                caps.add(cap)
                cap *= 2
        caps = sorted(caps)
        # ``ns`` (FilterResult.qp_us) is the time inside ProxSuite's init/update and solve calls.
        if stage == "primary":
            mu_in = cfg.primary_mu_in
        elif problem.staged or stage == "tracking":
            mu_in = cfg.lexicographic_mu_in
        else:
            mu_in = _PROXSUITE_MU_IN
        qp = self._qps.get(key)
        if qp is None:
            qp = self._qps[key] = self._new_qp(nv, bucket)
            qp.settings.default_mu_in = ws.mu_in = mu_in
            qp.settings.max_iter = ws.max_iter = caps[0]
            t = time.perf_counter_ns()
            qp.init(ws.H, g, None, None, C, lower, ws.upper, l_box, u_box, compute_preconditioner=False)
        else:
            if ws.max_iter != caps[0]:
                qp.settings.max_iter = ws.max_iter = caps[0]
            if ws.mu_in != mu_in:
                qp.settings.default_mu_in = ws.mu_in = mu_in
            t = time.perf_counter_ns()
            # H (2 I) and the upper row bounds (inf) never change: None keeps ProxSuite's copy.
            qp.update(None, g, None, None, C, lower, None, l_box, u_box, update_preconditioner=False)
        qp.solve()
        ns = time.perf_counter_ns() - t
        results = qp.results
        info = results.info
        iterations = int(info.iter)
        done = caps[0]
        settings = qp.settings
        for cap in caps[1:]:
            z = np.array(results.z, dtype=float)
            x = self._polished_iterate(ws, k, z, np.array(results.x, dtype=float), idx)
            if x is not None or info.status == _SOLVED:
                break
            if probed and self._certified_infeasible(z, problem, rows, idx, lo, hi):
                self._proven_infeasible = True
                return np.array(results.x, dtype=float) * np.nan, False, iterations, ns
            # Not solved, not proven infeasible: carry on from the iterate (x, y, z).
            settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            settings.max_iter = ws.max_iter = cap - done
            t = time.perf_counter_ns()
            qp.solve()
            ns += time.perf_counter_ns() - t
            settings.initial_guess = self._initial_guess
            results = qp.results
            info = results.info
            iterations += int(info.iter)
            done = cap
        else:
            x = self._polished_iterate(ws, k, np.array(results.z, dtype=float), np.array(results.x, dtype=float), idx)
        if x is not None:  # the exact optimum (polish: passed the KKT test)
            solved = True
        else:
            x = np.array(results.x, dtype=float)
            solved = x.shape == (nv,) and info.status == _SOLVED and bool(np.isfinite(x).all())
        if x.shape == (nv,) and n_groups:
            x[n:] *= c[:n_groups]
        return x, solved, iterations, ns

    def _polished(self, ws: _Workspace, k: int, z: np.ndarray, idx: np.ndarray,
                  rounds: int = polish.ROUNDS) -> np.ndarray | None:
        """The exact optimum of the QP in ``ws`` for the active set of the multipliers ``z``
        (``services.safety.polish``), or None if it fails the KKT test. On success the set is
        kept (as indices ``idx`` of the cycle's rows) for the next QP's guess. The NumPy
        reference of the compiled ``kernels.guessed`` / ``polished_iterate`` steps."""
        out = polish.polish(ws.C, ws.lower, k, ws.l_box, ws.u_box, ws.g, z, rounds=rounds, act_rows=ws.act_rows,
                            act_state=ws.act_state, act_lam=ws.act_lam)
        if out is None:
            return None
        count = int(ws.act_rows[0])
        prev = self._prev_rows
        prev[0] = count
        prev[1:1 + count] = idx[ws.act_rows[1:1 + count]]
        self._prev_lam[:count] = ws.act_lam[:count]
        self._prev_state[:] = ws.act_state[:self.n]
        self._last_polished = True
        return out

    def _guessed(self, ws: _Workspace, k: int, idx: np.ndarray) -> np.ndarray | None:
        """The optimum of the QP in ``ws`` from a guessed active set, or None if no guess passes
        the KKT test. Tried in order: the set the cycle's previous polished QP ended with (a
        re-centred pass, the next working-set round or stage: often the same set), then the box-
        only optimum's (``polish.guess_multipliers``, ``previous_multipliers``). The NumPy
        reference of ``kernels.guessed`` (which ``kernels.answer_qp`` runs)."""
        if not self.config.polish:
            return None
        if self._prev_rows[0] >= 0:
            z = polish.previous_multipliers(idx, self._prev_rows, self._prev_state, self.n, ws.C, ws.lower, k,
                                            ws.l_box, ws.u_box, ws.g)
            x = self._polished(ws, k, z, idx, polish.GUESS_ROUNDS)
            if x is not None:
                return x
        return self._polished(ws, k, polish.guess_multipliers(ws.C, ws.lower, k, ws.l_box, ws.u_box, ws.g), idx,
                              polish.GUESS_ROUNDS)

    def _dual(self, ws: _Workspace, k: int, idx: np.ndarray, problem: _Problem, rows: BarrierRows,
              lo: np.ndarray, hi: np.ndarray, c: np.ndarray, warm: bool = False) -> tuple[int, np.ndarray | None]:
        """The QP in ``ws`` by the dual active-set method (``services.safety.dual_active_set``),
        nothing taken on trust: ``(1, x)`` when its optimum's active set passes the polish's KKT
        test (``x`` that point, the set kept as a guess's is), ``(2, None)`` when its certificate
        proves the strict rows infeasible in the box (``_certified_infeasible``), ``(3, None)``
        when it proves the QP's strict and capped relaxed rows infeasible, ``(0, None)`` when it
        decides nothing (ProxSuite then solves the QP). With ``warm``, the method starts from the
        cycle's previous polished set (``polish.previous_multipliers``). The NumPy reference of
        ``kernels.dual_solved`` (which ``kernels.answer_qp`` runs)."""
        z = ws.z
        if warm:
            z[:] = polish.previous_multipliers(idx, self._prev_rows, self._prev_state, self.n, ws.C, ws.lower, k,
                                               ws.l_box, ws.u_box, ws.g)
        status = dual_active_set.solve(ws.C, ws.lower, k, ws.l_box, ws.u_box, ws.g, z, dual_active_set.STEPS,
                                       warm)
        if status == dual_active_set.OPTIMAL:
            x = self._polished(ws, k, z, idx)
            return (0, None) if x is None else (1, x)
        if status == dual_active_set.INFEASIBLE:
            if self._certified_infeasible(z, problem, rows, idx, lo, hi):
                return 2, None
            if problem.group_cap.size and self._certified_infeasible(z, problem, rows, idx, lo, hi, c):
                return 3, None
        return 0, None

    def _polished_iterate(self, ws: _Workspace, k: int, z: np.ndarray, x: np.ndarray,
                          idx: np.ndarray) -> np.ndarray | None:
        """The optimum from a ProxSuite iterate: the active set of its multipliers ``z``, else the
        set its primal ``x`` holds tight (``polish.tight_multipliers``); None if neither passes."""
        if not self.config.polish:
            return None
        if self.use_kernels:  # the same steps in one compiled call
            out = np.empty(ws.g.shape[0])
            if not kernels.polished_iterate(ws.C, ws.lower, k, ws.l_box, ws.u_box, ws.g, z, x, idx, self._prev_rows,
                                            self._prev_state, self._prev_lam, self.n, polish.PRIMAL_TOLERANCE,
                                            polish.DUAL_TOLERANCE, polish.PIVOT_TOLERANCE, polish.ACTIVE_MULTIPLIER,
                                            polish.TIGHT_TOLERANCE, polish.ROUNDS, ws.z, out, ws.act_rows,
                                            ws.act_state, ws.act_lam):
                return None
            self._last_polished = True
            return out
        out = self._polished(ws, k, z, idx)
        if out is not None or x.shape[0] != ws.g.shape[0]:
            return out
        return self._polished(ws, k, polish.tight_multipliers(ws.C, ws.lower, k, ws.l_box, ws.u_box, x), idx)

    @property
    def _stage_lp(self):
        """``_stage_lp_point``'s solver (``services.safety.stage_lp``), created on first use."""
        if self._stage_lp_solver is None:
            from services.safety.stage_lp import StageLP

            self._stage_lp_solver = StageLP()
        return self._stage_lp_solver

    def _stage_lp_point(self, problem: _Problem, rows: BarrierRows, lo: np.ndarray, hi: np.ndarray,
                        start: np.ndarray) -> np.ndarray | None:
        """The joint velocity of the stage's exact LP optimum, or None if the LP fails.

        ``min delta_k`` over ``[qdot; delta]`` s.t. the stage's rows (``C_i qdot + delta_g(i) >=
        l_i``, strict rows without ``delta``), the fixed levels' ``0 <= delta_g <= cap_g``, the
        box. Only for a stage its re-centred passes did not certify (~0.5 % of the bench's
        stages); a pass centred at this point then leaves an excess of order ``mu`` over the
        optimum. With the kernels: ``kernels.stage_lp``, an active-set method from ``start`` (the
        stage's last pass; ~15-80 us), which the compiled driver calls too; where it finds no
        answer, and on the NumPy path, HiGHS (``services.safety.stage_lp``, ~0.2-0.8 ms here),
        its reference."""
        n = self.n
        active = self._all_rows(rows.lower.shape[0]) if problem.active is None else problem.active
        if self.use_kernels:
            x = np.empty(n + problem.group_cap.shape[0])
            if kernels.stage_lp(rows.C, rows.lower, problem.group_of_row, active, problem.group_cap,
                                problem.stage_group, lo, hi, start, self._lp_steps, self.config.check_tolerance, x):
                return x[:n]
        use = active & np.isfinite(rows.lower)
        groups = problem.group_of_row[use]
        ng = problem.group_weight.size
        A = np.zeros((groups.size, n + ng))
        A[:, :n] = rows.C[use]
        relaxed = np.flatnonzero(groups >= 0)
        A[relaxed, n + groups[relaxed]] = 1.0
        cost = np.zeros(n + ng)
        cost[n + problem.stage_group] = 1.0
        col_lower = np.concatenate([lo, np.zeros(ng)])
        col_upper = np.concatenate([hi, problem.group_cap])  # an infinite cap: no upper bound
        x = self._stage_lp.solve(cost, A, rows.lower[use], col_lower, col_upper)
        if x is None:
            return None
        return np.minimum(np.maximum(x[:n], lo), hi)

    def _stage_lower_bound(self, problem: _Problem, rows: BarrierRows, lo: np.ndarray, hi: np.ndarray) -> float:
        """A lower bound on the stage's ``delta*`` (the LP ``min t`` s.t. its level's rows
        ``C_i q + t >= l_i``, the strict rows ``C_i q >= l_i``, the fixed levels' rows ``C_i q
        >= l_i - cap_g``, ``q`` in the box), from the multipliers of the last polished QP, or 0.

        Weak duality with any ``w >= 0`` on the level's rows (``sum w = 1``) and ``v >= 0`` on
        the others: every feasible point has ``t >= sum w_i (l_i - C_i q) - sum v_i (C_i q -
        l'_i)``, hence ``t >= w^T l + v^T l' - reach(C^T (w + v))`` (``reach``: the largest value
        of that linear function over the box). The multipliers only choose ``w`` and ``v``
        (unscaled: ``lam_i / norm_i``); the bound itself is exact arithmetic on the rows, so it
        holds however accurate they are. Near the stage's optimum it is tight."""
        count = int(self._prev_rows[0])
        if not self._last_polished or count <= 0 or problem.stage_group < 0:
            return 0.0
        perf = self.config.performance_weight if problem.performance_weight is None else problem.performance_weight
        if self.use_kernels:
            return float(kernels.stage_lower_bound(rows.C, rows.lower, self._prev_rows, self._prev_lam,
                                                   problem.group_of_row, problem.group_weight, problem.group_cap,
                                                   perf, problem.stage_group, lo, hi))
        act = self._prev_rows[1:1 + count]
        lam = np.maximum(self._prev_lam[:count], 0.0)
        groups = problem.group_of_row[act]
        relaxed = groups >= 0
        c = np.sqrt(perf / problem.group_weight)
        Ca = rows.C[act]
        sq = np.einsum("ij,ij->i", Ca, Ca)
        sq[relaxed] += c[groups[relaxed]] ** 2
        w = lam / np.sqrt(np.maximum(sq, 1e-24))
        own = groups == problem.stage_group
        total = w[own].sum()
        if not total > 0.0:
            return 0.0
        w /= total
        lower = rows.lower[act].copy()
        other = relaxed & ~own
        lower[other] -= problem.group_cap[groups[other]]  # inf cap: no bound from that row
        use = w > 0.0
        if not np.isfinite(lower[use]).all():
            return 0.0
        s = w[use] @ Ca[use]
        top = s @ (0.5 * (lo + hi)) + np.abs(s) @ (0.5 * (hi - lo))  # reach(s)
        bound = float(w[use] @ lower[use] - top)
        return bound if bound > 0.0 else 0.0

    def _certified_infeasible(self, z: np.ndarray, problem: _Problem, rows: BarrierRows, idx: np.ndarray,
                              lo: np.ndarray, hi: np.ndarray, c: np.ndarray | None = None) -> bool:
        """True if the multipliers ``z`` of an unsolved QP prove its strict rows infeasible (with
        ``c``, the relaxation groups' scales ``c_g``: its strict and relaxed rows together).

        Farkas: with multipliers ``w >= 0`` on the (unnormalised) rows ``C_i qdot + delta_g(i) >=
        lower_i`` of the QP (``delta_g`` only on relaxed rows, ``0 <= delta_g <= cap_g``), every
        point of the box has ``w^T (C qdot + delta) <= reach`` (the largest value of that linear
        function over the box and the caps; an uncapped group in it proves nothing). If ``reach <
        w^T lower - check_tolerance * sum(w)``, no point of the box satisfies these rows even
        within the check tolerance, so no answer of this QP could pass the tests of
        ``_solve_working_set``: the QP fails exactly as the rest of the iteration cap would have
        ended. ``w`` comes from the multipliers of the rows' lower bounds (``-z``, scaled back by
        the row norms ``fill_qp`` divided by), ProxSuite's dual iterate or a certificate of
        ``services.safety.dual_active_set``, but the test itself is exact and independent of
        the solver's accuracy."""
        k = len(idx)
        if z.shape[0] < k:
            return False
        caps = problem.group_cap if c is not None else _NO_GROUPS
        if self.use_kernels:
            return bool(kernels.farkas(z, rows.C, rows.lower, idx, problem.group_of_row,
                                       _NO_GROUPS if c is None else c, caps, lo, hi, self.config.check_tolerance))
        lower = rows.lower[idx]
        groups = problem.group_of_row[idx]
        used = (groups < caps.shape[0]) & np.isfinite(lower)
        y = np.where(used, -z[:k], 0.0)
        y[~(y > 0)] = 0.0  # also drops NaN
        if not y.any():
            return False
        Ck = rows.C[idx]
        sq = (Ck * Ck).sum(axis=1)
        relaxed = used & (groups >= 0)
        if relaxed.any():
            sq[relaxed] += c[groups[relaxed]] ** 2
        norms = np.sqrt(sq)
        norms[norms < 1e-12] = 1.0
        w = y / norms
        w /= w.sum()
        if not np.isfinite(w).all():
            return False
        s = Ck.T @ w
        top = s @ (0.5 * (lo + hi)) + np.abs(s) @ (0.5 * (hi - lo))  # reach(s)
        if relaxed.any():
            sd = np.bincount(groups[relaxed], weights=w[relaxed], minlength=caps.shape[0])
            if not np.isfinite(caps[sd > 0]).all():
                return False
            top += sd[sd > 0] @ caps[sd > 0]
        return bool(top < w[used] @ lower[used] - self.config.check_tolerance)

    def _new_qp(self, nv: int, bucket: int):
        cfg = self.config
        dense = proxsuite.proxqp.dense
        # H is diagonal; the primal-dual LDLT backend measured fastest for these sizes.
        qp = dense.QP(nv, 0, bucket, True, dense.HessianType.Diagonal, dense.DenseBackend.PrimalDualLDLT)
        s = qp.settings
        s.max_iter = cfg.max_iter
        s.max_iter_in = cfg.max_iter_in
        s.eps_abs = cfg.eps_abs
        s.eps_rel = 0.0
        # Without the duality-gap test ProxSuite can stop early at a point with wrong
        # multipliers on inactive rows (seen at small performance weights: answers off by
        # 1e-2 rad/s); with it the answer no longer depends on the cost scaling.
        s.check_duality_gap = True
        s.eps_duality_gap_abs = cfg.eps_abs
        s.eps_duality_gap_rel = 0.0
        # ProxSuite's primal-infeasibility test fired spuriously on small padded working
        # sets whose answer satisfied every row (9 of 4000 coverage samples); a truly
        # infeasible problem ends at the iteration cap anyway (ProxSuite reports it as
        # MAX_ITER_REACHED: module doc), so the test is
        # switched off and only PROXQP_SOLVED counts.
        s.eps_primal_inf = 1e-300
        s.initial_guess = self._initial_guess
        s.verbose = False
        return qp

    def _status(self, stage: str, rows: BarrierRows, level_of_row: np.ndarray, qdot: np.ndarray) -> str:
        """``degraded`` / ``infeasible`` by stage, else ``relaxed`` if any row is violated."""
        if stage == "secondary":
            return "degraded"
        if stage == "last_resort":
            return "infeasible"
        worst = self._violations(rows, level_of_row, qdot)[0]
        return "relaxed" if worst > self.config.relaxed_tolerance else "ok"

    def _violations(self, rows: BarrierRows, level_of_row: np.ndarray, qdot: np.ndarray) -> tuple[float, dict]:
        """An answer's largest ``lower - C qdot`` over every row (-inf without rows), and the
        relaxation each level of the body rows uses, ``max(0, max lower - C qdot)`` (its
        ``deltas``). Kept for the same ``qdot`` within the cycle: ``_status`` and ``_result`` of
        one answer both need it."""
        cached = self._viol_of
        if cached[0] is qdot:
            return cached[1]
        k, m = rows.h.shape
        body = k * m
        if self.use_kernels and _exact(qdot, (self.n,)):  # one compiled pass
            worst = float(kernels.violations(rows.C, rows.lower, level_of_row, body, qdot, self._per_level))
            deltas = self._deltas(level_of_row, body, m)
        else:
            viol = rows.lower - rows.C @ qdot
            worst = float(viol.max()) if viol.size else -np.inf
            deltas = {}
            if body:
                per_obstacle = viol[:body].reshape(k, m).max(axis=1).tolist()
                for lv, value in zip(level_of_row[:body:m].tolist(), per_obstacle):
                    value = value if value > 0.0 else 0.0
                    deltas[lv] = value if value > deltas.get(lv, 0.0) else deltas.get(lv, 0.0)
        answer = (worst, deltas)
        self._viol_of = (qdot, answer)
        return answer

    def _deltas(self, level_of_row: np.ndarray, body: int, m: int) -> dict[int, float]:
        """Each level's relaxation from ``kernels.violations``'s ``per_level`` output (level
        order: the obstacles' order, as ``_violations``'s NumPy code gives it)."""
        if not body:
            return {}
        values = self._per_level.tolist()
        return {lv: values[lv] for lv in level_of_row[:body:m].tolist()}

    def _result(
        self,
        qdot: np.ndarray,
        status: str,
        stage: str,
        rows: BarrierRows,
        level_of_row: np.ndarray,
        iterations: int,
        qp_ns: int,
        t0: int,
        attempts: list[str],
        all_hold: bool = False,
    ) -> FilterResult:
        """The cycle's result; ``all_hold`` when every row is known to hold (the fast path: every
        level's relaxation is 0)."""
        if all_hold:
            k, m = rows.h.shape
            deltas: dict[int, float] = dict.fromkeys(level_of_row[:k * m:m].tolist(), 0.0) if k * m else {}
            qps = guessed = dual = 0
        else:
            deltas = self._violations(rows, level_of_row, qdot)[1]
            counts, tally = self._qp_count, self._tally.tolist()
            qps, guessed, dual = counts[0] + tally[0], counts[1] + tally[1], counts[2] + tally[2]
        return FilterResult(
            qdot=qdot,
            status=status,
            stage=stage,
            h=rows.h,
            deltas=deltas,
            iterations=iterations,
            solve_us=(time.perf_counter_ns() - t0) / 1e3,
            qp_us=qp_ns / 1e3,
            attempts=attempts,
            qps=qps,
            guessed=guessed,
            dual=dual,
        )


_SCALAR_LIMITS: dict[tuple[float, int], np.ndarray] = {}


def _exercise_kernels(config: FilterConfig) -> None:
    """Run a 3-joint point robot (identity Jacobian, at rest; velocity-level barrier, no margin,
    so the cases below reach the stages they name) through every stage of the filter once, in
    lexicographic mode (its compiled and its Python driver) and hcbf mode
    (``HierarchicalCBFFilter.warm_up``). The rows and braking
    kernels also see the real geometry in the service's own warm-up cycles."""
    from dataclasses import replace

    plain = replace(config, acceleration_aware={}, epsilon=0.0)
    modes = ("lexicographic", "lexicographic", "hcbf")
    filters = [HierarchicalCBFFilter(3, replace(plain, mode=mode)) for mode in modes]
    # The second runs the Python driver of the staged solves, which the compiled one hands the
    # stages that need ProxSuite (or an LP point ``kernels.stage_lp`` does not find): otherwise
    # the first such cycle would make the driver's own kernel calls' first calls from Python
    # inside the loop (measured: a 12-13 ms cycle).
    filters[1].compiled_lexicographic = False
    geometry = GeometryState.spheres(np.zeros((1, 3)), np.eye(3)[None], np.array([0.05]))
    box = np.ones(3)
    x, y = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    # Three heads 120 degrees apart, each pushing the robot away: any two rows can hold, not all
    # three (a three-row Farkas certificate, which the pairwise test cannot give).
    spread = [np.cos(a) * x + np.sin(a) * y for a in (0.0, 2 * np.pi / 3, 4 * np.pi / 3)]
    cases = (
        ([2 * x], [0 * x], [0]),  # far: the fast path
        ([0.3 * x], [-0.5 * x], [0]),  # the head ahead: one QP (a guessed active set)
        ([0.3 * x, 0.2 * y, -0.2 * y], [-0.5 * x, -1.5 * y, 1.5 * y], [0, 1, 2]),  # levels 1, 2 relaxed
        ([-0.2 * x, 0.2 * x, 0.2 * y], [x, -0.6 * x, 0 * y], [0, 0, 1]),  # level 0: two rows apart, secondary
        ([-0.2 * u for u in spread], [s * u for s, u in zip((0.35, 0.4, 0.45), spread)], [0, 0, 0]),  # Farkas
        ([0.12 * x, -0.2 * x], [-2.0 * x, 0.3 * x], [0, 0]),  # the head too fast: last resort
    )
    for pos, vel, levels in cases:
        obstacles = SphereObstacles(np.array(pos, float), np.array(vel, float), np.full(len(pos), 0.05),
                                    np.array(levels))
        for filt in filters:
            for perf in (0.5 * x, np.array([0.4, -0.3, 0.2])):
                filt.solve_geometry(perf, geometry, obstacles, -box, box, dq=np.zeros(3))
    # A QP solved by ProxSuite (no guess, no dual active-set method), its polish and probe; and
    # the three heads through ProxSuite, whose dual iterate gives the Farkas certificate.
    strict = HierarchicalCBFFilter(3, replace(plain, mode="hcbf", polish_guess=False, dual_active_set=False))
    obstacles = SphereObstacles(np.array([0.3 * x, 0.25 * y]), np.array([-0.5 * x, -0.4 * y]), np.full(2, 0.05),
                                np.array([0, 1]))
    strict.solve_geometry(0.5 * (x + y), geometry, obstacles, -box, box, dq=np.zeros(3))
    pos, vel, levels = cases[4]
    obstacles = SphereObstacles(np.array(pos, float), np.array(vel, float), np.full(len(pos), 0.05), np.array(levels))
    strict.solve_geometry(0.5 * x, geometry, obstacles, -box, box, dq=np.zeros(3))


def _per_joint(value: np.ndarray | float, n: int) -> np.ndarray:
    """A limit as one contiguous float per joint (a scalar is every joint's).

    Called three times per cycle with the model's arrays and the module's scalar defaults: an
    array already in that form is returned as it is, a scalar's array is cached (read-only)."""
    if type(value) is np.ndarray and value.shape == (n,) and value.dtype == np.float64 \
            and value.flags.c_contiguous:
        return value
    if isinstance(value, float):
        cached = _SCALAR_LIMITS.get((value, n))
        if cached is None:
            if len(_SCALAR_LIMITS) > 64:
                _SCALAR_LIMITS.clear()
            cached = _SCALAR_LIMITS[(value, n)] = np.full(n, value)
            cached.flags.writeable = False
        return cached
    return np.ascontiguousarray(np.broadcast_to(np.asarray(value, dtype=float), (n,)))


def braking_reduction(
    rows: BarrierRows,
    obstacles: SphereObstacles,
    dq: np.ndarray | None,
    a_max: np.ndarray | float,
    j_max: np.ndarray | float,
    fraction: float,
    v_max: np.ndarray | float = _V_MAX,
) -> np.ndarray:
    """Per body row: the distance (m) the row's closing motion needs to stop (module doc).

    ``v_c = max(0, min(A pdot, e) - (A J) dq)`` (``dq`` None: at rest), decelerated at
    ``a_r = fraction * sum_i |(A J)_i| a_max_i`` with jerk ``j_r`` likewise: the fastest
    jerk-limited stop of ``shared.robot.braking``. ``e = sum_i |(A J)_i| v_max_i`` is the fastest
    the row can open at the joints' speed limits: an approach faster than that cannot be outrun
    whatever the braking, so only the part up to ``e`` counts (counting all of it tightens the
    row the most exactly where it cannot be kept, which only makes the strict level infeasible
    sooner: measured in docs/results.md). Unactuated rows (no joint can brake them) and opening
    rows get 0."""
    k, m = rows.h.shape
    body = k * m
    C = rows.C[:body]
    n = C.shape[1]
    absC = np.abs(C)
    closing_obstacle = np.einsum("kma,ka->km", rows.normal, obstacles.velocities).reshape(body)
    escape = absC @ np.broadcast_to(np.asarray(v_max, dtype=float), (n,))
    v_c = np.minimum(closing_obstacle, escape) - (C @ dq if dq is not None else 0.0)
    a_r = fraction * absC @ np.broadcast_to(np.asarray(a_max, dtype=float), (n,))
    j_r = fraction * absC @ np.broadcast_to(np.asarray(j_max, dtype=float), (n,))
    out = np.zeros(rows.lower.shape[0])
    ok = (v_c > 0) & (a_r > 1e-9) & rows.actuated[:body]
    if ok.any():
        out[:body][ok] = braking.stop_distance_from_cruise(v_c[ok], a_r[ok], j_r[ok])
    return out
