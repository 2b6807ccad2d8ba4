"""Which keypoints (or body parts) to join with a line when drawing a person.

Perception sources name their points (``BodyParts.keypoint_names``, ``BodyParts.names``); the
drawing joins every pair of this table whose two names are both present. Names are compared
normalised (lower case, ``-``/space -> ``_``), so the ZED ``BODY_34`` names (``LEFT_SHOULDER``),
BlazePose / MediaPipe names (``left_shoulder``) and the short names of the simulated person
(``head``, ``right_hand``) all match. Unknown names are drawn as points only.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["SKELETON_EDGES", "normalise", "skeleton_strips"]


def _side(pairs: list[tuple[str, str]]) -> list[tuple[str, str]]:
    out = []
    for a, b in pairs:
        for side in ("left", "right"):
            out.append((a.replace("{s}", side), b.replace("{s}", side)))
    return out


#: Pairs of normalised names joined by a line (ZED BODY_34 / BlazePose / simulated person).
SKELETON_EDGES: tuple[tuple[str, str], ...] = tuple(
    [
        # spine and head (ZED BODY_34)
        ("pelvis", "naval_spine"),
        ("naval_spine", "chest_spine"),
        ("chest_spine", "neck"),
        ("neck", "head"),
        ("head", "nose"),
        # coarse person (simulated / few parts): head - torso - hands
        ("head", "torso"),
        ("neck", "torso"),
        ("torso", "pelvis"),
    ]
    + _side(
        [
            # ZED BODY_34 arms and legs
            ("chest_spine", "{s}_clavicle"),
            ("{s}_clavicle", "{s}_shoulder"),
            ("neck", "{s}_shoulder"),
            ("{s}_shoulder", "{s}_elbow"),
            ("{s}_elbow", "{s}_wrist"),
            ("{s}_wrist", "{s}_hand"),
            ("{s}_hand", "{s}_handtip"),
            ("{s}_wrist", "{s}_thumb"),
            ("pelvis", "{s}_hip"),
            ("{s}_hip", "{s}_knee"),
            ("{s}_knee", "{s}_ankle"),
            ("{s}_ankle", "{s}_foot"),
            ("{s}_ankle", "{s}_heel"),
            ("nose", "{s}_eye"),
            ("{s}_eye", "{s}_ear"),
            # BlazePose extras
            ("{s}_wrist", "{s}_index"),
            ("{s}_wrist", "{s}_pinky"),
            ("{s}_ankle", "{s}_foot_index"),
            ("{s}_heel", "{s}_foot_index"),
            ("{s}_shoulder", "{s}_hip"),
            # coarse person
            ("torso", "{s}_shoulder"),
            ("head", "{s}_hand"),
        ]
    )
    + [("left_shoulder", "right_shoulder"), ("left_hip", "right_hip")]
)

_EDGE_SET = frozenset(SKELETON_EDGES)


def normalise(name: str) -> str:
    return name.strip().lower().replace("-", "_").replace(" ", "_")


def skeleton_strips(
    names: Sequence[str], points: np.ndarray, groups: Sequence[int] | None = None
) -> list[np.ndarray]:
    """Line segments (2 x 3 arrays) between the named points that the table joins.

    ``groups`` (e.g. track ids) keeps the skeletons of several people apart: only points of
    the same group are joined. A direct edge is preferred; the coarse "head - hand" edge is
    used only when the arm between them (shoulder/elbow/wrist) is absent.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(names) != len(pts):
        raise ValueError(f"{len(names)} names for {len(pts)} points")
    grp = list(groups) if groups is not None else [0] * len(pts)
    index: dict[tuple[int, str], int] = {}
    for i, n in enumerate(names):
        index.setdefault((int(grp[i]), normalise(n)), i)
    strips: list[np.ndarray] = []
    for g in sorted(set(int(x) for x in grp)):
        present = {n for (gg, n) in index if gg == g}
        for a, b in SKELETON_EDGES:
            if a in present and b in present:
                if a == "head" and b.endswith("_hand"):
                    side = b.split("_")[0]
                    if {f"{side}_shoulder", f"{side}_elbow", f"{side}_wrist"} & present:
                        continue
                strips.append(np.stack([pts[index[(g, a)]], pts[index[(g, b)]]]))
    return strips
