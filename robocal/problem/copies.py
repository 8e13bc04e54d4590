"""The ``with_*`` copies of a problem (other noise levels, prior spread, free mask, robust row weights, readings left
out; the decorrelated weighting) and :meth:`sample_subset`, the mini-batch of sequential solvers.

A copy shares every array it does not replace with its source and never changes one in place (the cached row scale
of :mod:`robocal.problem.noisemodel` rests on that).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Self

import numpy as np
from numpy.typing import NDArray

from ..kinematics import N_KIN
from .blocks import ResidualBlocks
from .layout import BoolArray

FloatArray = NDArray[np.float64]


class ProblemCopies(ResidualBlocks):
    """Copies of a problem with one aspect changed."""

    def _copy(self) -> Self:
        """A shallow copy: the same attributes (arrays shared, not copied)."""
        other = type(self).__new__(type(self))
        other.__dict__.update(self.__dict__)
        return other

    def with_noise(self, sigma_L: float, sigma_D: float, sigma_q: Any, x: FloatArray | None = None) -> Self:
        """Same problem with other noise levels (mm, mm, deg per joint); ``x`` moves the point where the joint
        gains are evaluated (default: keep it)."""
        other = self._copy()
        sq = np.broadcast_to(np.asarray(sigma_q, dtype=float), (6,)).copy()
        if x is not None:
            other.gain_c, other.gain_p = self.joint_gains(x)
        other._set_noise(float(sigma_L), float(sigma_D), sq)
        return other

    def with_prior(self, prior_len_mm: float, prior_ang_deg: float) -> Self:
        """Same problem with another DH prior spread (σ of the lengths in mm, of the angles in deg)."""
        other = self._copy()
        other.config = replace(self.config, prior_len_mm=float(prior_len_mm), prior_ang_deg=float(prior_ang_deg))
        other.prior_sigma = other._prior_base(float(prior_len_mm), float(prior_ang_deg)) * np.sqrt(self.prior_mult)
        return other

    def with_prior_multiples(self, mult: FloatArray) -> Self:
        """Same problem with the prior variance of each DH parameter multiplied by ``mult`` (30,): a parameter that
        absorbs the error of an exactly dependent one held at nominal (d2 for d3 on parallel joints) carries the
        spread of both."""
        other = self._copy()
        other.prior_mult = np.asarray(mult, dtype=float).copy()
        base = self._prior_base(self.config.prior_len_mm, self.config.prior_ang_deg)
        other.prior_sigma = base * np.sqrt(other.prior_mult)
        return other

    def decorrelated(self) -> Self:
        """Same problem with each cable and plane row weighted by its own marginal σ (the L–D correlation of the
        joint noise dropped): for solvers that treat the cable and plane blocks apart (AMPC)."""
        if not self.config.use_plane or not np.any(self.cross):
            return self
        other = self._copy()
        C = self.sample_covariance(*self.noise)
        other.cross = np.zeros(self.n_samples)
        sig = self.row_sigma.copy()
        sig[: self.n_samples] = np.sqrt(C[:, 0, 0])
        other.row_sigma = sig
        return other

    def with_row_weights(self, w: FloatArray) -> Self:
        """Same problem with robust weights (data_rows,) in [0, 1] on the weighted data rows (IRLS)."""
        w = np.asarray(w, dtype=float)
        if w.shape != (self.data_rows,):
            raise ValueError(f"row weights: expected shape ({self.data_rows},), got {w.shape}")
        other = self._copy()
        other.row_weight = np.clip(w, 0.0, 1.0)
        return other

    def with_cable_readings_out(self, samples: NDArray[np.bool_]) -> Self:
        """Same problem with the cable readings of the samples ``samples`` (N,) left out (the sample's dial reading
        stays): the gross cable glitches ``--exclude-outliers`` removes."""
        samples = np.asarray(samples, dtype=bool)
        if samples.shape != (self.n_samples,):
            raise ValueError(f"samples: expected shape ({self.n_samples},), got {samples.shape}")
        other = self._copy()
        out = self.row_out.copy()
        out[: self.n_samples] |= samples
        other.row_out = out
        return other

    def with_free(self, free: BoolArray) -> Self:
        """Same problem with another free mask (the prior block follows the free DH parameters)."""
        cfg = replace(self.config, dh_free=tuple(bool(b) for b in free[:N_KIN]))
        other = self._copy()
        other.config = cfg
        other.free = np.asarray(free, dtype=bool).copy()
        n_prior = int(other.free[:N_KIN].sum())
        start = self.blocks["prior"].start
        npl, K = len(self.plane_labels), cfg.drift_order
        other.blocks = dict(self.blocks)
        other.blocks["prior"] = slice(start, start + n_prior)
        other.blocks["drift_prior"] = slice(start + n_prior, start + n_prior + npl * K)
        other.n_rows = start + n_prior + npl * K
        return other

    def sample_subset(self, idx: Any) -> Self:
        """Same parameter vector, bounds, free mask and plane references, only the samples ``idx`` (index array
        or mask): the mini-batch of sequential solvers (EKF/UKF/PF). The prior blocks are kept."""
        idx = np.flatnonzero(np.asarray(idx)) if np.asarray(idx).dtype == bool else np.asarray(idx, dtype=int)
        if idx.size == 0:
            raise ValueError("no samples to calibrate")
        n0 = self.n_samples
        keep = np.zeros(0, dtype=bool)
        other = self._copy()
        other.data = self.data.subset(idx)
        other.n_samples = int(idx.size)
        for name in ("plane_index", "group_index", "s", "drift_basis", "gain_c", "gain_p", "cross"):
            setattr(other, name, getattr(self, name)[idx])
        n, n_prior, n_dp = other.n_samples, int(self.free[:N_KIN].sum()), len(self.plane_labels) * self.config.drift_order
        other.blocks = {"cable": slice(0, n)}
        off = n
        if self.config.use_plane:
            other.blocks["plane"] = slice(off, off + n)
            off += n
        if self.n_points:
            keep = np.isin(self.point_idx, idx)
            pos = {int(v): i for i, v in enumerate(idx.tolist())}
            other.point_idx = np.array([pos[int(v)] for v in self.point_idx[keep]], dtype=int)
            other.point_meas = self.point_meas[keep]
            other.n_points = int(other.point_idx.size)
            if other.n_points:
                other.blocks["point"] = slice(off, off + 3 * other.n_points)
                off += 3 * other.n_points
        other.blocks["prior"] = slice(off, off + n_prior)
        other.blocks["drift_prior"] = slice(off + n_prior, off + n_prior + n_dp)
        other.n_rows = off + n_prior + n_dp
        other.data_rows = off
        other._set_noise(*self.noise)
        w = [self.row_weight[:n0][idx]] + ([self.row_weight[n0:2 * n0][idx]] if self.config.use_plane else [])
        if other.n_points:
            w.append(self.row_weight[self.blocks["point"]].reshape(-1, 3)[keep].reshape(-1))
        other.row_weight = np.concatenate(w)
        out = [self.row_out[:n0][idx]] + ([self.row_out[n0:2 * n0][idx]] if self.config.use_plane else [])
        if other.n_points:
            out.append(self.row_out[self.blocks["point"]].reshape(-1, 3)[keep].reshape(-1))
        other.row_out = np.concatenate(out)
        return other

