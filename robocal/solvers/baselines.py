"""The paper's baseline solvers (Table II), registered under their method names.

M1 ``pso`` (robocal.solvers.pso), M2 ``ekf`` and M5 ``ukf`` (robocal.solvers.kalman), M4 ``sa``
(robocal.solvers.sa), M6 ``ls`` (robocal.solvers.ls), M7 ``pf`` (robocal.solvers.pf); M3 ``lm`` is the reference
(robocal.solvers.lm). All share ``solve(problem, x0=None, *, callback=None, seed=0, max_iter=..., **options)``.
"""

from __future__ import annotations

from . import register
from .kalman import solve_ekf, solve_ukf
from .ls import solve_ls
from .pf import solve_pf
from .pso import solve_pso
from .sa import solve_sa

register("pso", solve_pso)
register("ekf", solve_ekf)
register("sa", solve_sa)
register("ukf", solve_ukf)
register("ls", solve_ls)
register("pf", solve_pf)

__all__ = ["solve_ekf", "solve_ls", "solve_pf", "solve_pso", "solve_sa", "solve_ukf"]
