"""Comparing two filter configurations on the same states (unit tests of the filter's shortcuts).

Import as ``from filter_pairs import ...`` (``tests/`` is on ``sys.path``: see ``support``).
"""

from __future__ import annotations

import numpy as np


def same_or_rescued(a, b, atol: float) -> bool:
    """Check two ``FilterResult``s of one state: True if ``a`` rescued a stage ``b`` failed (their
    attempts first differ where ``a`` solved a stage ``b`` did not: a shortcut found the optimum
    of a QP ProxSuite did not solve within its cap); otherwise assert the same stage, status and
    point (within ``atol``) and return False."""
    if a.attempts != b.attempts:
        at = next(i for i, (x, y) in enumerate(zip(a.attempts, b.attempts)) if x != y)
        stage = a.attempts[at].split(":")[0]
        assert (a.attempts[at], b.attempts[at]) == (f"{stage}:solved", f"{stage}:not-solved"), (a.attempts, b.attempts)
        return True
    assert (a.stage, a.status) == (b.stage, b.status)
    np.testing.assert_allclose(a.qdot, b.qdot, atol=atol)
    return False
