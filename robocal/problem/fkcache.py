"""The per-thread forward-kinematics cache every residual and joint-gain evaluation goes through."""

from __future__ import annotations

import threading
from collections import OrderedDict

import numpy as np
from numpy.typing import NDArray

from ..kinematics import RobotModel, fk_batch, fk_jacobian

FloatArray = NDArray[np.float64]


class _FkCache(threading.local):
    """The last few forward-kinematics evaluations of this thread, by (joint data, DH vector, tool).

    Fits re-evaluate the same kinematics often: a set-up-only fit keeps the DH at nominal (every iteration has
    the same FK), LM evaluates the Jacobian at the point whose residual it just computed, and the model choice
    refits candidates that share kinematics. Keys hash the joint data's bytes (and the entry keeps a copy to
    compare with), so a reused or modified array can never return stale numbers.
    """

    SIZE = 8

    def __init__(self) -> None:
        self.entries: OrderedDict[tuple[int, bytes, bytes], tuple[FloatArray, FloatArray, FloatArray,
                                                                  FloatArray | None, FloatArray | None]] = OrderedDict()

    def get(self, robot: RobotModel, q_deg: FloatArray, tool_T: FloatArray | None,
            jac: bool) -> tuple[FloatArray, FloatArray, FloatArray | None, FloatArray | None]:
        """TCP p (N, 3), tool axis z (N, 3) and, with ``jac``, their kinematic Jacobians (N, 3, 30) for ``robot``
        at q."""
        dh = robot.kin_params
        base_T = robot.base_transform() if robot.has_base else None
        key = (hash(q_deg.tobytes()), dh.tobytes() + (b"" if base_T is None else base_T.tobytes()),
               b"" if tool_T is None else tool_T.tobytes())
        e = self.entries.get(key)
        if e is not None and (not jac or e[3] is not None) and np.array_equal(e[0], q_deg):
            self.entries.move_to_end(key)
            return e[1], e[2], e[3], e[4]
        if jac:
            p, z, Jp, Jz = fk_jacobian(robot, q_deg)
        else:  # residual only: the vectorised FK without the DH Jacobian (same numbers, several times faster)
            pb, zb = fk_batch(dh[None, :], q_deg, tool_T, base_T)
            p, z, Jp, Jz = pb[0], zb[0], None, None
        for a in (p, z, Jp, Jz):
            if a is not None:
                a.flags.writeable = False  # shared between callers: read-only
        self.entries[key] = (q_deg.copy(), p, z, Jp, Jz)
        while len(self.entries) > self.SIZE:
            self.entries.popitem(last=False)
        return p, z, Jp, Jz


_FK = _FkCache()
