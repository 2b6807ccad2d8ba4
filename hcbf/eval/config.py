"""Every parameter of the experiments that the paper leaves open, in one place.

The paper (Maithani et al., Sections 4-4.1, Tables 1-3, Figs. 3, 7-11) states the scenario
dynamics of Table 2, the filter weights of Section 4.1 and the qualitative set-ups of Table 1
and Fig. 11, but not durations, radii, task geometry, the person's motion, or the 2-DOF arm.
Each such choice is a field of the schema below (``EvalConfig`` and its sections: type, range,
default and the reason for its value); ``DEFAULTS`` is the same as plain dicts. ``hcbf eval ...
--config FILE.yaml`` deep-merges a YAML/JSON file over the defaults (same nesting), then
``--set section.key=value`` items, so a reader can change any of them without editing code; the
merged configuration is written into every result JSON (``"config"``), so every number in
``docs/results.md`` names its inputs. Every layer is checked against the schema by
``shared.config``'s loader (``check_config``): an unknown key at any depth (with a
did-you-mean), a wrong type or a value out of range is an error naming the file and line.

Values that the paper *does* state are marked ``# paper``; everything else is ``# ours``.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from services.scenario import DEFAULT_TRAJECTORY, TABLE2_SPHERES
from shared.config import ConfigError, UnknownConfigKeyError
from shared.config import load_config as load_schema
from shared.config_errors import parse_marked, unknown_key_message
from shared.config_fields import bounded

# ---- the schema: every key, its type, range and default ---------------------------------------
# ``DEFAULTS`` (the plain dicts the experiments read) is derived from these dataclasses; a file is
# deep-merged over it and the result checked against them by shared.config's loader (unknown keys,
# types, ranges), so a bad key or value names the file and line. Mappings of user-chosen names are
# ``dict[str, Entry]``; ``safety`` / ``trajectory`` / ``perception`` sections are checked by their
# own strict builders when the runs are built (services.safety.params,
# services.controller.trajectories, services.scenario).

_METHODS = ("cbf", "hcbf", "lexicographic")
#: A field read with ``.get`` and left out of ``DEFAULTS`` while unset.
_OPTIONAL = "hcbf.eval.optional"


def _optional(**bounds: Any) -> Any:
    """A key that may be absent (``None`` = absent; left out of ``DEFAULTS``)."""
    checks = bounded(None, **bounds).metadata if bounds else {}
    return field(default=None, metadata={**checks, _OPTIONAL: True})


def _methods() -> Any:
    return bounded(default_factory=lambda: list(_METHODS), choices=_METHODS)


def _paper_safety(**extra: Any) -> Any:
    """Section 4.1: gamma 1.0, beta blue 500 / green 250, performance weight 200."""
    return field(default_factory=lambda: {"gamma": 1.0, "beta": {1: 500.0, 2: 250.0}, "performance_weight": 200.0,
                                          **copy.deepcopy(extra)})


def _radii() -> Any:
    # ours: sphere radii (m); the paper does not state them (services.scenario.TABLE2_SPHERES).
    return bounded(default_factory=lambda: {name: radius for name, _prio, radius in TABLE2_SPHERES}, ge=0.0, unit="m")


def _pair(lo: float, hi: float) -> Any:
    return field(default_factory=lambda: [lo, hi])


@dataclass
class ReportSection:
    # ``hcbf eval all`` only: besides Table 3 at its default size (the paper's 10 seeds), the
    # report summarises the same experiment over this many seeds (seeds 0..9 are the same runs),
    # because 10 runs per cell give violation-rate intervals of [0, 0.28] at best. 0 disables.
    table3_seeds: int = bounded(100, ge=0)
    note: str | None = _optional()


@dataclass
class Table3Section:
    seeds: int = bounded(10, ge=1)  # paper: 10 runs per scenario. Seed s draws the start positions (Table 2 ranges).
    first_seed: int = bounded(0, ge=0)  # ours: runs use seeds first_seed .. first_seed + seeds - 1
    scenarios: list[str] = field(default_factory=lambda: ["easy", "medium", "hard"])  # paper, Table 2
    # paper: without / with relaxation variable; ours: the lexicographic mode (issue 12)
    methods: list[str] = _methods()
    duration: float = bounded(20.0, gt=0.0, unit="s")  # ours: the paper gives no run length. 20 s lets even
    # the Easy spheres (start 0.75-1.2 m away at 0.05 m/s) reach the arm.
    dt: float = bounded(0.01, gt=0.0, unit="s")  # ours: control/integration step of the in-process loop (100 Hz).
    # ours: the task while the spheres chase the end effector; the paper does not say which.
    trajectory: dict[str, Any] = field(default_factory=lambda: dict(DEFAULT_TRAJECTORY))
    radii: dict[str, float] = _radii()
    # ours: robot link sphere radii (m) for fr3_link2..7; null = shared.robot.model defaults.
    link_radii: dict[str, float] | None = bounded(None, ge=0.0, unit="m")
    # paper: gamma 1.0, beta blue 500 / green 250, performance weight 200 (Section 4.1).
    # ours: the paper's velocity-level barrier (the services' acceleration-aware one is off)
    safety: dict[str, Any] = _paper_safety(epsilon=0.0, acceleration_aware={})
    # ours: confidence level of the violation-rate intervals (Wilson score interval).
    ci_level: float = bounded(0.95, gt=0.0, lt=1.0)
    # ours: how many seeds the Markdown table in the paper's layout shows (paper: 10).
    layout_rows: int = bounded(10, ge=0)
    # Read when present (the fidelity and geometry variants set them): sphere mirroring, levels,
    # barrier geometry and the simulated perception chain.
    mirror: dict | None = _optional()
    priorities: dict | None = _optional()
    geometry: str | None = _optional()
    perception: dict[str, Any] | None = _optional()


@dataclass
class HumanSection:
    """The simulated person of Table 1 / Figs. 7-10 (hcbf.eval.human).

    The paper's person was real and "instructed to vary the position of their head and hand
    randomly"; we simulate someone standing across the table from the robot who reaches for the
    tool with one hand, pauses, leans in to look, and shifts their weight. Coordinates: robot base
    frame, z = 0 is the table top the robot stands on, +x points from the robot towards the person.
    Calibration (the only one): the standing distance and the pause/hold durations were set once,
    on 3 runs per task, so that the person spends roughly as much time near the tool as the
    paper's Table 1 distances suggest (head ~0.7 m, hand ~0.5-0.6 m on average); Table 1's d_rel
    is therefore mostly a property of this model, not a test of the filter.
    """

    stand_x: list[float] = _pair(1.10, 1.30)  # torso reference x (m): across a ~1 m deep bench from the robot
    stand_y: list[float] = _pair(-0.25, 0.25)  # torso reference y (m) at the start
    shift_y: list[float] = _pair(-0.30, 0.30)  # range of later sideways weight shifts (m)
    shift_interval: list[float] = _pair(3.0, 8.0)  # s between weight shifts
    shift_speed: list[float] = _pair(0.10, 0.40)  # peak torso speed of a shift (m/s); walking-pace < 1.6
    head_offset: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.75])  # head above the torso point (m): standing at a bench
    shoulder_offset: list[float] = field(default_factory=lambda: [-0.05, -0.20, 0.50])  # right shoulder (m)
    hand_rest_offset: list[float] = field(default_factory=lambda: [-0.15, -0.25, 0.10])  # hand resting at the table edge (m)
    arm_reach: float = bounded(0.80, gt=0.0, unit="m")  # max shoulder-to-hand distance: adult arm plus a little trunk lean
    lean_max: float = bounded(0.40, ge=0.0, unit="m")  # max head displacement from upright when leaning in
    # ISO 13855 approach speeds: 1.6 m/s body (head, torso), 2.0 m/s hand/arm. Hard caps.
    v_body_max: float = bounded(1.6, gt=0.0, unit="m/s")
    v_hand_max: float = bounded(2.0, gt=0.0, unit="m/s")
    hand_pause: list[float] = _pair(1.0, 4.0)  # s the hand rests between reaches
    hand_reach_speed: list[float] = _pair(0.3, 1.2)  # peak speed of a reach (m/s), minimum-jerk profile
    hand_retract_speed: list[float] = _pair(0.3, 0.8)  # peak speed of the retraction (m/s)
    hand_hold: list[float] = _pair(0.3, 1.5)  # s the hand stays at the tool
    hand_gap: list[float] = _pair(-0.02, 0.20)  # intended surface gap to the tool at the end of a reach (m);
    # negative = the person means to touch it
    hand_follow: float = bounded(0.5, ge=0.0, le=1.0)  # probability that the hand follows the moving tool while holding
    hand_follow_speed: float = bounded(0.3, ge=0.0, unit="m/s")  # cap while following
    head_pause: list[float] = _pair(1.5, 5.0)  # s upright between leans
    head_lean_speed: list[float] = _pair(0.10, 0.40)  # peak speed of a lean (m/s)
    head_hold: list[float] = _pair(0.5, 3.0)  # s leaned in
    head_lean_depth: list[float] = _pair(0.10, 0.35)  # how far the head moves towards the tool (m)
    head_min_distance: float = bounded(0.30, ge=0.0, unit="m")  # the lean stops this far (centre to tool centre)
    head_with_reach: float = bounded(0.5, ge=0.0, le=1.0)  # probability that a reach also starts a lean (looking at the tool)
    sway_amplitude: float = bounded(0.005, ge=0.0, unit="m")  # postural sway
    sway_frequency: list[float] = _pair(0.15, 0.40)  # Hz


@dataclass
class GeometrySection:
    """ours: issue 9's comparison of the filter's geometry against the real robot (hcbf.eval.geometry)."""

    seeds: int = bounded(10, ge=1)  # per Table 3 scenario, each run with paper and fr3_hand
    # camera latency (s) of the fast-hand runs (30 Hz)
    fast_hand_latencies: list[float] = bounded(default_factory=lambda: [0.05, 0.1], ge=0.0, unit="s")


@dataclass
class Table1Section:
    runs: int = bounded(10, ge=1)  # paper: 10 runs per trajectory
    first_seed: int = bounded(0, ge=0)
    duration: float = bounded(30.0, gt=0.0, unit="s")  # ours
    dt: float = bounded(0.01, gt=0.0, unit="s")  # ours
    # ours: the four Table 1 tasks, with services.controller.trajectories defaults.
    trajectories: dict[str, dict[str, Any]] = field(default_factory=lambda: {
        "pick_place": {"type": "pick_place"},
        "circle_xy": {"type": "circle_xy"},
        "circle_yz": {"type": "circle_yz"},
        "square": {"type": "square"},
    })
    # paper: "barrier functions between the end-effector and the human head and hand" -
    # one robot sphere at the flange. Its radius (m) is ours: it encloses a Franka Hand.
    ee_radius: float = bounded(0.10, ge=0.0, unit="m")
    head_radius: float = bounded(0.12, ge=0.0, unit="m")  # ours: ~ half a head length
    hand_radius: float = bounded(0.06, ge=0.0, unit="m")  # ours: a hand around the palm
    # ours: the paper gives no beta or gamma for the experiment; we reuse Section 4.1's
    # gamma 1.0 / performance weight 200 and the lower (green) weight 250 for the hand.
    safety: dict[str, Any] = field(default_factory=lambda: {
        "gamma": 1.0, "beta": {1: 250.0}, "performance_weight": 200.0, "epsilon": 0.0, "acceleration_aware": {}})
    roi_distance: float = bounded(0.6, gt=0.0, unit="m")  # paper: instances with d < 0.6 m or v_rel < 0 are averaged
    # paper: the hierarchical filter; ours (issue 12): the same runs with the other methods too
    methods: list[str] = bounded(default_factory=lambda: ["hcbf", "cbf", "lexicographic"], choices=_METHODS)


@dataclass
class Fig10Section:
    runs_per_trajectory: int = bounded(10, ge=1)  # paper: 40 runs = 4 trajectories x 10 (same runs as Table 1)
    roi_distance: float = bounded(0.6, gt=0.0, unit="m")  # paper: ROI x < 0.6 m, y < 0 m/s
    plot_every: int = bounded(20, ge=1)  # ours: scatter every 20th sample (the hulls use all of them)


@dataclass
class Fig11Obstacle:
    priority: int = bounded(ge=0)
    radius: float = bounded(ge=0.0, unit="m")
    start: list[float] = field(default_factory=list)
    #: [vx, vy, 0] makes an obstacle move in a straight line instead
    velocity: list[float] | None = _optional()


@dataclass
class Fig11Spring:
    """Eq. 17 constants, vmax in m/s."""

    k: float = bounded(6.0, gt=0.0)
    b: float = bounded(0.2, ge=0.0)
    vmax: float = bounded(0.8, gt=0.0, unit="m/s")


@dataclass
class Fig11Panel:
    beta: float | None = _optional(gt=0.0)
    delta_max: float | None = _optional(gt=0.0)


@dataclass
class Fig11Section:
    """Fig. 11: a 2-DOF planar arm (z-axis revolute joints, links along x) holding its end
    effector at a goal while two spheres (red, priority 0; green, priority 1) chase it from two
    sides with the spring-damper of Eq. 17. Geometry, speeds, gamma and epsilon are ours (the paper
    gives none). Why gamma 4 and epsilon 0.2: a relaxed row enforces
    dh/dt >= -gamma h - delta = -gamma (h + delta / gamma), so a cap c on delta keeps
    h >= -c / gamma, i.e. a surface gap of at least epsilon - c / gamma. With the paper's cap
    0.6 that is 0.2 - 0.15 = 0.05 m (green kept clear, panel 4); a cap of 3 allows
    0.2 - 0.75 < 0 (contact, panel 5). With epsilon = 0 no cap could keep green clear.
    """

    link_lengths: list[float] = bounded(default_factory=lambda: [1.0, 1.0], gt=0.0, unit="m")
    ee_start: list[float] = field(default_factory=lambda: [0.9, 0.5, 0.0])  # m, also the held goal; q0 by inverse kinematics
    v_max: float = bounded(2.0, gt=0.0, unit="rad/s")  # joint speed limit
    ee_radius: float = bounded(0.05, ge=0.0, unit="m")
    obstacles: dict[str, Fig11Obstacle] = field(default_factory=lambda: {
        "red": Fig11Obstacle(priority=0, radius=0.15, start=[0.3, 0.55, 0.0]),
        "green": Fig11Obstacle(priority=1, radius=0.15, start=[0.95, -0.1, 0.0]),
    })
    spring: Fig11Spring = field(default_factory=Fig11Spring)
    gamma: float = bounded(4.0, gt=0.0)
    epsilon: float = bounded(0.2, ge=0.0, unit="m")  # the safety margin of Eq. 11
    performance_weight: float = bounded(200.0, gt=0.0)
    duration: float = bounded(1.5, gt=0.0, unit="s")  # until the spheres have met the end effector
    dt: float = bounded(0.01, gt=0.0, unit="s")
    # The five panels: (1) set-up, (2) no relaxation, (3) green relaxed, (4) green relaxed
    # with its delta capped at 0.6 (paper), (5) a high cap. Panels 4-5 use a cheap beta so
    # that only the cap limits the relaxation.
    panels: dict[str, Fig11Panel] = field(default_factory=lambda: {
        "relaxed": Fig11Panel(beta=1000.0),
        "capped": Fig11Panel(beta=5.0, delta_max=0.6),
        "high_cap": Fig11Panel(beta=5.0, delta_max=3.0),
    })


@dataclass
class CoverageSection:
    """Fig. 3's numerical coverage test: random obstacle configurations around the FR3 and one QP
    each, plain CBF (Eq. 14) vs hierarchical (Eq. 15), 18 CBF rows + joint box."""

    samples: int = bounded(2000, ge=1)  # per configuration set
    seed: int = bounded(0, ge=0)
    configurations: list[str] = field(default_factory=lambda: ["q0", "random"])  # start configuration of the sims, and uniform q
    # surface gap (barrier value h) of each sphere to the random robot sphere it is placed
    # next to (m), >= 0 as in Lemma 1 (x(t) in the safe set); a neighbouring link sphere
    # can still be closer, so a few samples start with some h slightly below 0
    gap: list[float] = _pair(0.0, 0.15)
    speed: list[float] = _pair(0.0, 0.15)  # sphere speed towards the end effector (m/s), Table 2's range
    dt: float = bounded(0.01, gt=0.0, unit="s")  # the sims' acceleration window: box = +-a_max dt around dq = 0
    radii: dict[str, float] = _radii()
    safety: dict[str, Any] = _paper_safety()
    nominal_speed: float = bounded(0.5, gt=0.0, unit="rad/s")  # scale of the random performance command


@dataclass
class ScenarioSetup:
    geometry: str | None = _optional()
    epsilon: float | None = _optional(ge=0.0)
    perception: dict[str, Any] | None = _optional()
    safety: dict[str, Any] | None = _optional()


@dataclass
class ScenariosSection:
    """Issue 12: scenarios of our own where priority matters (hcbf.eval.scenarios)."""

    names: list[str] = field(default_factory=lambda: ["head_sweep", "leaning", "squeeze"])
    methods: list[str] = _methods()
    seeds: int = bounded(5, ge=1)  # ours: runs per cell; each seed shifts every part's waypoints by <= jitter
    first_seed: int = bounded(0, ge=0)
    jitter: float = bounded(0.03, ge=0.0, unit="m")
    duration: float = bounded(15.0, gt=0.0, unit="s")
    dt: float = bounded(0.01, gt=0.0, unit="s")
    # the measurement the issue starts from: the paper's weights
    safety: dict[str, Any] = _paper_safety()
    setups: dict[str, ScenarioSetup] = field(default_factory=lambda: {
        "paper": ScenarioSetup(geometry="paper", epsilon=0.0, perception={}, safety={"acceleration_aware": {}}),
        # the services' geometry, margin and barrier, a 30 Hz camera 50 ms late with 3 mm noise
        "fr3_hand": ScenarioSetup(geometry="fr3_hand", epsilon=0.02,
                                  perception={"rate_hz": 30.0, "latency_s": 0.05, "noise_m": 0.003}),
    })


@dataclass
class TwoHeads:
    """Two priority-0 spheres (red and blue, blue starting opposite red about the end effector so
    they close in from both sides) and a capped green: exercises the secondary stage."""

    priorities: dict = field(default_factory=lambda: {"red": 0, "blue": 0, "green": 1})
    delta_max: dict = field(default_factory=lambda: {1: 0.01})
    mirror: dict | None = field(default_factory=lambda: {"blue": "red"})


@dataclass
class Fr3HandVariant:
    """Table 3 on the services' set-up: capsule geometry, epsilon 0.02, the acceleration-aware
    barrier on level 0, a 30 Hz camera 50 ms late with 3 mm noise and the reaction margin."""

    geometry: str = "fr3_hand"
    epsilon: float = bounded(0.02, ge=0.0, unit="m")
    acceleration_aware: dict = field(default_factory=lambda: {0: True})
    perception: dict[str, Any] = field(default_factory=lambda: {"rate_hz": 30.0, "latency_s": 0.05, "noise_m": 0.003})


@dataclass
class FidelitySection:
    """Issue 12: the fidelity follow-ups of the independent read of results.md
    (hcbf.eval.fidelity), each a Table 3 variant (same scenarios and task) with fewer seeds."""

    seeds: int = bounded(10, ge=1)
    methods: list[str] = _methods()
    # the paper states gamma 1.0; the RMSE ordering of the methods may depend on it
    gammas: list[float] = bounded(default_factory=lambda: [0.5, 1.0, 2.0, 4.0], gt=0.0)
    # equal radii: the blue/green ordering without the radius difference (ours: blue's 0.07)
    equal_radius: float = bounded(0.07, ge=0.0, unit="m")
    two_heads: TwoHeads = field(default_factory=TwoHeads)
    fr3_hand: Fr3HandVariant = field(default_factory=Fr3HandVariant)


@dataclass
class FastHandSection:
    """Issue 9 / 12: a fast hand (priority 0) seen by a 30 Hz camera with latency; the old margin
    rule (legacy) against the reaction-time margin, with and without the acceleration-aware
    barrier (hcbf.eval.fast_hand, built on hcbf/scenarios/fast_hand.yaml)."""

    speeds: list[float] = bounded(default_factory=lambda: [1.0, 1.5, 2.0], gt=0.0, unit="m/s")  # of the approach
    latencies: list[float] = bounded(default_factory=lambda: [0.05, 0.1], ge=0.0, unit="s")
    stop_x: list[float] = _pair(0.40, 0.50)  # where the hand stops (m; the robot's hand is near x = 0.47)
    margins: list[str] = bounded(default_factory=lambda: ["legacy", "reaction"], choices=("legacy", "reaction", "none"))
    braking: list[bool] = field(default_factory=lambda: [False, True])
    method: str = bounded("hcbf", choices=_METHODS)


@dataclass
class TimeseriesSection:
    """Figs. 7-9: one long run with the simulated person, plus the same run with nobody there."""

    seed: int = bounded(3, ge=0)
    duration: float = bounded(40.0, gt=0.0, unit="s")
    dt: float = bounded(0.01, gt=0.0, unit="s")
    trajectory: dict[str, Any] = field(default_factory=lambda: {"type": "pick_place"})  # has rests, like the paper's t > 42 s


@dataclass
class EvalConfig:
    #: Worker processes (spawn start method). The machines here have 2 cores.
    jobs: int = bounded(2, ge=1)
    report: ReportSection = field(default_factory=ReportSection)
    table3: Table3Section = field(default_factory=Table3Section)
    human: HumanSection = field(default_factory=HumanSection)
    geometry: GeometrySection = field(default_factory=GeometrySection)
    table1: Table1Section = field(default_factory=Table1Section)
    fig10: Fig10Section = field(default_factory=Fig10Section)
    fig11: Fig11Section = field(default_factory=Fig11Section)
    coverage: CoverageSection = field(default_factory=CoverageSection)
    scenarios: ScenariosSection = field(default_factory=ScenariosSection)
    fidelity: FidelitySection = field(default_factory=FidelitySection)
    fast_hand: FastHandSection = field(default_factory=FastHandSection)
    timeseries: TimeseriesSection = field(default_factory=TimeseriesSection)


def _plain(value: Any) -> Any:
    """Dataclasses as plain dicts, unset optional keys left out (the experiments use ``.get``)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if not (f.metadata.get(_OPTIONAL) and getattr(value, f.name) is None)}
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


#: The defaults as the experiments read them: ``cfg["table3"]["seeds"]``.
DEFAULTS: dict[str, Any] = _plain(EvalConfig())


def deep_merge(base: dict, override: dict) -> dict:
    """``base`` updated recursively by ``override`` (new dict; lists and scalars replace).

    A section whose ``type`` changes is replaced, not merged: ``trajectory: {type: square}`` over
    the default circle must not keep the circle's ``center``/``radius`` (the square's builder
    would reject them, or worse, use them). Without ``type`` it merges (``{period: 6}`` keeps the
    default circle's other keys).
    """
    out = copy.deepcopy(base)
    for key, value in (override or {}).items():
        old = out.get(key)
        if isinstance(value, dict) and isinstance(old, dict) and value.get("type", old.get("type")) == old.get("type"):
            out[key] = deep_merge(old, value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def check_config(cfg: Mapping[str, Any], source: str = "", lines: Mapping[str, int] | None = None) -> None:
    """Check a whole (merged) config against the schema: unknown keys at any depth, types, ranges.

    Raises :class:`shared.config.ConfigError` (a ``ValueError``) naming ``source`` (and the line
    in ``lines``), the key path and the bad value, e.g.
    ``cfg.yaml:2: unknown key 'table3.sedes' (did you mean 'seeds'?)``.
    """
    try:
        load_schema(EvalConfig, env_prefix="", data=cfg, data_name=source, data_lines=lines, noun="key")
    except UnknownConfigKeyError as exc:
        if not exc.parent:  # the top level holds sections
            exc.message = unknown_key_message(exc.field, exc.name, exc.known, what="section")
        raise


def _set_layer(item: str) -> dict[str, Any]:
    """``--set a.b=VALUE`` as ``{a: {b: VALUE}}`` (VALUE parsed as YAML)."""
    key, sep, value = item.partition("=")
    parts = key.strip().split(".")
    if not sep or not all(parts):
        raise ConfigError(key, f"bad override {item!r}: expected --set section.key=value")
    try:
        nested: Any = yaml.safe_load(value)
    except yaml.YAMLError:
        nested = value
    for part in reversed(parts):
        nested = {part: nested}
    return nested


def load_config(
    path: str | Path | None = None, overrides: dict | None = None, sets: Sequence[str] = ()
) -> dict[str, Any]:
    """The defaults, deep-merged with the YAML/JSON file ``path``, then ``overrides`` (a mapping),
    then ``sets`` (``--set section.key=value`` items); each layer is checked as it is merged.

    Unknown keys, wrong types, values out of range and syntax errors raise ``ValueError`` naming
    the file and line (or the ``--set`` item), e.g. ``cfg.yaml:2: unknown key 'table3.sedes'
    (did you mean 'seeds'?)``.
    """
    layers: list[tuple[Any, str, Mapping[str, int]]] = []
    if path is not None:
        raw, lines = parse_marked(Path(path).read_text(encoding="utf-8"), str(path))
        if raw is not None and not isinstance(raw, dict):
            raise ValueError(f"{path}: the eval config must be a mapping")
        layers.append((raw or {}, str(path), lines))
    if overrides:
        layers.append((overrides, "", {}))
    layers.extend((_set_layer(item), f"--set {item}", {}) for item in sets)
    cfg = copy.deepcopy(DEFAULTS)
    for data, source, lines in layers:
        cfg = deep_merge(cfg, data)
        check_config(cfg, source, lines)
    return cfg


def jsonable(value: Any) -> Any:
    """Config/results with int dict keys and tuples made JSON-friendly (keys as strings)."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, (str, bytes)):
        try:
            return value.item()
        except (AttributeError, ValueError):
            pass
    return value
