"""Robot model for the CBFs: Pinocchio kinematics plus collision spheres on the links.

The safety filter needs, per robot sphere ``j``, its centre ``p_j(q)`` and the positional
Jacobian ``J_j(q)`` (Eq. 13); the performance controller needs the end-effector position and
its positional Jacobian ``J_ee`` (Eq. 5-8). Both are points rigidly attached to a joint frame,
so one formula serves all of them. With Pinocchio's world-frame joint Jacobian ``J = [J_v; J_w]``
(the spatial velocity of the body, expressed at the world origin), a point ``p`` attached to the
body moves with ``pdot = (J_v - [p]_x J_w) qdot`` for the columns that support that body.

``compute(q)`` runs one forward-kinematics + Jacobian pass and returns every point and Jacobian
at once, vectorised over the spheres (this sits on the 1 kHz safety path). For a tree of revolute
joints the compiled path computes the joint poses and ``J`` itself (``kernels.chain``, compared
with Pinocchio in tests/unit/test_kernels.py) and leaves Pinocchio's ``data`` untouched; code
that reads ``data`` runs Pinocchio's own kinematics first.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from shared.robot import dh, kernels, limits
from shared.robot.geometry import (
    BOX,
    CAPSULE,
    PAPER_GEOMETRY,
    SPHERE,
    CollisionModel,
    GeometryState,
    Primitive,
    load_collision_model,
)

FR3_URDF = Path(__file__).with_name("fr3.urdf")

#: Default sphere radii (m) for the last six FR3 links (link2..link7). The paper does not state
#: its radii; these roughly enclose the FR3 link housings around each link's midpoint.
DEFAULT_LINK_RADII: dict[str, float] = {
    "fr3_link2": 0.09,
    "fr3_link3": 0.08,
    "fr3_link4": 0.09,
    "fr3_link5": 0.08,
    "fr3_link6": 0.07,
    "fr3_link7": 0.06,
}


@dataclass(frozen=True)
class SphereSpec:
    """A collision sphere rigidly attached to ``link`` at ``offset`` (in that link's frame)."""

    name: str
    link: str
    offset: tuple[float, float, float]
    radius: float

    def __post_init__(self) -> None:
        if not np.all(np.isfinite(self.offset)) or len(self.offset) != 3:
            raise ValueError(f"sphere {self.name!r}: offset must be 3 finite numbers")
        if not np.isfinite(self.radius) or self.radius < 0:
            raise ValueError(f"sphere {self.name!r}: radius must be finite and >= 0, got {self.radius}")


def _segment_in_link_frame(link_index: int) -> np.ndarray:
    """Origin of the next frame (joint link_index+1 or the flange) in frame ``link_index``."""
    rows = (*dh.DH_JOINTS, dh.DH_FLANGE)
    a, d, alpha = rows[link_index]  # row link_index is the transform from frame link_index
    return np.array([a, -np.sin(alpha) * d, np.cos(alpha) * d])


def fr3_link_spheres(
    radii: dict[str, float] | None = None, per_link: int = 1
) -> list[SphereSpec]:
    """Spheres along the FR3 links, centred on each link segment (paper: one per link midpoint).

    ``per_link`` spheres are spread evenly along the segment from a link's joint origin to the
    next joint origin (at fractions (k + 0.5) / per_link), so ``per_link=1`` is the midpoint.
    """
    radii = dict(DEFAULT_LINK_RADII if radii is None else radii)
    if per_link < 1:
        raise ValueError("per_link must be >= 1")
    out = []
    for link, radius in radii.items():
        if link not in dh.LINK_NAMES:
            raise ValueError(f"unknown FR3 link {link!r}; links are {', '.join(dh.LINK_NAMES[1:])}")
        index = dh.LINK_NAMES.index(link)
        if index == 0:
            raise ValueError("fr3_link0 is the fixed base; it needs no collision sphere")
        segment = _segment_in_link_frame(index)
        for k in range(per_link):
            frac = (k + 0.5) / per_link
            name = link if per_link == 1 else f"{link}_{k}"
            out.append(SphereSpec(name, link, tuple(float(v) for v in frac * segment), float(radius)))
    return out


def spheres_from_config(entries: Sequence[dict]) -> list[SphereSpec]:
    """Build sphere specs from config entries ``{name, link, offset, radius}``."""
    out = []
    for i, entry in enumerate(entries):
        missing = {"link", "offset", "radius"} - set(entry)
        if missing:
            raise ValueError(f"robot.spheres[{i}]: missing {sorted(missing)}")
        out.append(
            SphereSpec(
                str(entry.get("name", f"sphere{i}")),
                str(entry["link"]),
                tuple(float(v) for v in entry["offset"]),
                float(entry["radius"]),
            )
        )
    return out


@dataclass
class Kinematics:
    """Everything the controller and the filter need at one configuration."""

    q: np.ndarray
    ee_position: np.ndarray  # (3,)
    ee_jacobian: np.ndarray  # (3, n)
    sphere_positions: np.ndarray  # (m, 3)
    sphere_jacobians: np.ndarray  # (m, 3, n)
    sphere_radii: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    #: The barrier geometry at q (spheres, capsules, boxes); ``sphere_*`` above are its
    #: reference points (exactly the spheres for a sphere-only model).
    geometry: GeometryState | None = field(repr=False, default=None)


class RobotModel:
    """A fixed-base serial arm loaded from URDF, with points of interest on its links."""

    def __init__(
        self,
        urdf_path: str | Path = FR3_URDF,
        spheres: Sequence[SphereSpec] | None = None,
        ee_frame: str = dh.FLANGE_FRAME,
        a_max: np.ndarray | float = 10.0,
        fr3_rate_limits: bool | None = None,
        geometry: CollisionModel | str | None = None,
    ) -> None:
        """``geometry``: a collision model or preset name (default: the paper's spheres, which
        the paper's experiments use; the services pass ``shared.robot.geometry.DEFAULT_GEOMETRY``).
        ``spheres`` (legacy) gives a sphere-only model directly; the two are exclusive."""
        self.urdf_path = Path(urdf_path)
        self.model = pin.buildModelFromUrdf(str(self.urdf_path))
        self.data = self.model.createData()
        self.n = self.model.nv
        if self.model.nq != self.n:
            raise ValueError("only revolute/prismatic joints are supported (nq == nv)")
        self.q_min = np.array(self.model.lowerPositionLimit, dtype=float)
        self.q_max = np.array(self.model.upperPositionLimit, dtype=float)
        self.v_max = np.array(self.model.velocityLimit, dtype=float)
        self.a_max = np.broadcast_to(np.asarray(a_max, dtype=float), (self.n,)).copy()
        is_fr3 = self.model.name == "fr3"
        self.fr3_rate_limits = is_fr3 if fr3_rate_limits is None else fr3_rate_limits
        if spheres is not None and geometry is not None:
            raise ValueError("give either spheres or geometry, not both")
        if spheres is None and geometry is None:
            geometry = PAPER_GEOMETRY if is_fr3 else CollisionModel("none", [])
        if spheres is not None:
            geometry = CollisionModel(
                "spheres",
                [Primitive("sphere", s.link, s.name, s.radius, center=tuple(s.offset)) for s in spheres],
            )
        if isinstance(geometry, str):
            geometry = load_collision_model(geometry)
        self.geometry: CollisionModel = geometry
        prims = geometry.primitives
        self.spheres = [
            SphereSpec(p.name, p.frame, p.center, p.radius) for p in prims if p.type == "sphere"
        ]
        self.sphere_names = [p.name for p in prims]
        self.sphere_radii = np.array([p.radius for p in prims], dtype=float)
        self.primitive_kinds = np.array(
            [{"sphere": SPHERE, "capsule": CAPSULE, "box": BOX}[p.type] for p in prims], dtype=int
        )
        self.primitive_links = [p.link for p in prims]

        # Points of interest: each primitive's reference point (sphere/box centre, capsule end
        # a), then each primitive's second point (capsule end b; the reference point again
        # otherwise), then the end effector; each rigidly on a joint body.
        if not self.model.existFrame(ee_frame):
            raise ValueError(f"end-effector frame {ee_frame!r} not in {self.urdf_path.name}")
        ee = self.model.frames[self.model.getFrameId(ee_frame)]
        joints, offsets, rotations = [], [], []
        second = []
        for p in prims:
            if not self.model.existFrame(p.frame):
                raise ValueError(f"primitive {p.name!r}: link {p.frame!r} not in the model")
            frame = self.model.frames[self.model.getFrameId(p.frame)]
            joints.append(frame.parentJoint)
            ref = p.a if p.type == "capsule" else p.center
            offsets.append(frame.placement.act(np.asarray(ref, dtype=float)))
            second.append(frame.placement.act(np.asarray(p.b if p.type == "capsule" else ref, dtype=float)))
            axes = np.asarray(p.axes, dtype=float) if p.type == "box" else np.eye(3)
            rotations.append(axes @ frame.placement.rotation.T)  # rows: box axes in the body frame
        self._m = len(prims)
        self._half = np.array([p.half_extents if p.type == "box" else (0.0, 0.0, 0.0) for p in prims],
                              dtype=float).reshape(-1, 3)
        self._axes_body = np.array(rotations, dtype=float).reshape(-1, 3, 3)
        joints = joints + joints
        offsets = offsets + second
        joints.append(ee.parentJoint)
        offsets.append(ee.placement.translation.copy())
        self._point_joint = np.array(joints, dtype=int)
        self._point_offset = np.array(offsets, dtype=float).reshape(-1, 3)
        # Column mask: which joints move each point (the joint's support in the tree).
        mask = np.zeros((len(joints), self.n))
        for k, jid in enumerate(joints):
            for sj in self.model.supports[jid]:
                if sj > 0:
                    mask[k, self.model.joints[sj].idx_v] = 1.0
        self._point_mask = mask
        self._joint_ids = sorted(set(int(j) for j in joints))
        self._point_body = np.array([self._joint_ids.index(j) for j in joints], dtype=int)
        self._skew = np.zeros((len(joints), 3, 3))
        #: Compiled kernels for compute/velocity_bounds (False: the NumPy reference path).
        self.use_kernels = kernels.ENABLED
        self._sphere_only = bool((self.primitive_kinds == SPHERE).all())
        self._has_box = bool((self.primitive_kinds == BOX).any())
        self._zero_jw = np.zeros((self._m, 3, self.n))
        self._chain = self._revolute_chain()

    def _revolute_chain(self):
        """The joint data of ``kernels.chain`` if every joint is revolute about a fixed axis
        (then ``compute`` reads the joint poses from the kernel instead of Pinocchio's SE3
        objects), else None."""
        model = self.model
        principal = {"JointModelRX": (1.0, 0.0, 0.0), "JointModelRY": (0.0, 1.0, 0.0), "JointModelRZ": (0.0, 0.0, 1.0)}
        axes = np.zeros((model.njoints, 3))
        idx_v = np.zeros(model.njoints, dtype=np.int64)
        for i in range(1, model.njoints):
            joint = model.joints[i]
            name = joint.shortname()
            if name in principal:
                axes[i] = principal[name]
            elif name == "JointModelRevoluteUnaligned":
                axes[i] = np.asarray(joint.extract().axis, dtype=float)
            else:
                return None
            idx_v[i] = joint.idx_v
        placements = np.array([model.jointPlacements[i].homogeneous for i in range(model.njoints)], dtype=float)
        parents = np.array(list(model.parents), dtype=np.int64)
        return parents, placements, axes, idx_v, np.array(self._joint_ids, dtype=np.int64)

    def kernel_constants(self) -> tuple | None:
        """The model's constants in the order ``services.safety.kernels.step_rows`` takes them
        after its per-cycle arguments (those of ``compute``'s compiled path: the chain, the points,
        the primitives; then the joint limits and ``a_max``; then ``velocity_bounds``'s rate
        limits), or None where ``compute`` does not run the compiled chain (kernels off, or a
        joint that is not revolute about a fixed axis). Taken once: the arrays are the model's
        own, so a change of their values is seen, a new array assigned in their place is not."""
        if not self.use_kernels or self._chain is None:
            return None
        m = self._m
        return (
            *self._chain, self._point_body, self._point_offset, self._point_mask, self._sphere_only,
            self._axes_body, np.tile(np.eye(3), (m, 1, 1)), self.primitive_kinds,  # (a writable copy for any m)
            self.sphere_radii, self._half, self._zero_jw,
            self.q_min, self.q_max, self.v_max, self.a_max,
            bool(self.fr3_rate_limits), limits._RL_LOWER_STOP, limits._RL_UPPER_STOP, limits._RL_OFFSET,
            limits._RL_GAIN,
        )

    # -- limits --------------------------------------------------------------------------
    def velocity_bounds(self, q: np.ndarray, gamma_q: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
        """Admissible joint-velocity box at ``q`` (see ``shared.robot.limits``)."""
        if self.use_kernels and type(q) is np.ndarray and q.shape == (self.n,) and q.dtype == np.float64:
            if not kernels.finite(q):
                raise ValueError("q contains non-finite values")
            return kernels.velocity_bounds(
                q, self.q_min, self.q_max, self.v_max, float(gamma_q), bool(self.fr3_rate_limits),
                limits._RL_LOWER_STOP, limits._RL_UPPER_STOP, limits._RL_OFFSET, limits._RL_GAIN,
            )
        return limits.velocity_bounds(
            q, self.q_min, self.q_max, self.v_max, gamma_q=gamma_q, rate_limits=self.fr3_rate_limits
        )

    @property
    def q_mid(self) -> np.ndarray:
        return 0.5 * (self.q_min + self.q_max)

    # -- kinematics ----------------------------------------------------------------------
    def compute(self, q: np.ndarray) -> Kinematics:
        """Forward kinematics and positional Jacobians of every sphere and the end effector."""
        q = np.ascontiguousarray(q, dtype=float)  # (the kernels' one compiled layout)
        if q.shape != (self.n,):
            raise ValueError(f"q must have shape ({self.n},), got {q.shape}")
        if not (kernels.finite(q) if self.use_kernels else np.isfinite(q).all()):
            raise ValueError("q contains non-finite values")
        model, data = self.model, self.data
        m = self._m
        if self.use_kernels:
            if self._chain is not None:
                # The joint poses and the Jacobian from the kernel (the same products as
                # Pinocchio's, compared in tests/unit/test_kernels.py): reading Pinocchio's SE3
                # objects one by one costs more than computing them. Pinocchio's ``data`` is then
                # not updated.
                Hb, J = kernels.chain(q, *self._chain)
            else:
                pin.computeJointJacobians(model, data, q)  # also runs forward kinematics
                Hb = np.array([data.oMi[j].np for j in self._joint_ids])
                J = np.ascontiguousarray(data.J)
            p, Jp = kernels.points(Hb, self._point_body, self._point_offset, J, self._point_mask)
            Jw = self._zero_jw if self._sphere_only else kernels.angular(J, self._point_mask[:m])
            axes = None if self._sphere_only else kernels.box_axes(self._axes_body, Hb, self._point_body)
            return self._kinematics(q, p, Jp, Jw, axes)
        pin.computeJointJacobians(model, data, q)  # also runs forward kinematics
        J = data.J  # (6, n): spatial Jacobian in the world frame, [J_v; J_w]
        H = np.array([data.oMi[j].homogeneous for j in self._joint_ids])[self._point_body]
        p = (H[:, :3, :3] @ self._point_offset[:, :, None])[:, :, 0] + H[:, :3, 3]  # (m+1, 3)
        # pdot = J_v qdot + w x p with w = J_w qdot, so J_p = J_v - [p]_x J_w, masked to the
        # joints that support the point's body. [p]_x is built in a reused buffer (np.cross
        # costs ~20 us here; this path runs at 1 kHz).
        S = self._skew
        S[:, 0, 1] = -p[:, 2]
        S[:, 0, 2] = p[:, 1]
        S[:, 1, 0] = p[:, 2]
        S[:, 1, 2] = -p[:, 0]
        S[:, 2, 0] = -p[:, 1]
        S[:, 2, 1] = p[:, 0]
        Jp = (J[:3] - S @ J[3:]) * self._point_mask[:, None, :]  # (2m+1, 3, n)
        if self._sphere_only:
            Jw = self._zero_jw
            axes = None
        else:
            Jw = J[3:][None, :, :] * self._point_mask[:m, None, :]
            R = H[:m, :3, :3]
            axes = self._axes_body @ R.transpose(0, 2, 1)
        return self._kinematics(q, p, Jp, Jw, axes)

    def _kinematics(self, q: np.ndarray, p: np.ndarray, Jp: np.ndarray, Jw: np.ndarray, axes) -> Kinematics:
        m = self._m
        geometry = GeometryState(
            kind=self.primitive_kinds,
            a=p[:m],
            b=p[m : 2 * m],
            radius=self.sphere_radii,
            Jc=Jp[:m],
            Jw=Jw,
            axes=axes,
            half=self._half,
            names=self.sphere_names,
            links=self.primitive_links,
            sphere_only=self._sphere_only,
            has_box=self._has_box,
        )
        return Kinematics(  # p and Jp are this call's own arrays: views of them need no copy
            q=q.copy(),
            ee_position=p[-1],
            ee_jacobian=Jp[-1],
            sphere_positions=p[:m],
            sphere_jacobians=Jp[:m],
            sphere_radii=self.sphere_radii.copy(),
            geometry=geometry,
        )

    def frame_position(self, q: np.ndarray, frame: str) -> np.ndarray:
        """World position of a named frame (reference path for tests)."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self.data.oMf[self.model.getFrameId(frame)].translation.copy()

    def random_configuration(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """A uniformly random configuration ``margin`` rad inside the joint limits."""
        return rng.uniform(self.q_min + margin, self.q_max - margin)
