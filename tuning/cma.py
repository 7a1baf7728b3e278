"""(mu/mu_w, lambda)-CMA-ES with Hansen's standard settings, as an ask/tell object.

One implementation serves both the CMA-ES baseline (:func:`tuning.baselines.cma_es`,
from the configured gains over the whole box) and the tuner's polishing phase
(:func:`tuning.lm.polish`, from the refined gains with a small step size).
Samples are clipped to the box [lo, hi] (either may be infinite) and the
clipped points are what the distribution learns from.
"""

from __future__ import annotations

import numpy as np


class CMA:
    """The search distribution N(mean, sigma^2 C) and its update from ranked samples."""

    def __init__(self, mean, sigma: float, popsize: int, seed: int, lo=None, hi=None):
        mean = np.asarray(mean, float)
        n = mean.shape[0]
        if popsize < 2:
            raise ValueError(f"popsize must be at least 2 (got {popsize})")
        if not (np.isfinite(sigma) and sigma > 0):
            raise ValueError(f"sigma must be a positive number (got {sigma})")
        self.n, self.lam, self.mu = n, popsize, popsize // 2
        w = np.log(self.mu + 0.5) - np.log(np.arange(1, self.mu + 1))
        self.w = w / w.sum()
        mueff = self.mueff = 1.0 / np.sum(self.w**2)
        self.cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
        self.cs = (mueff + 2) / (n + mueff + 5)
        self.c1 = 2 / ((n + 1.3) ** 2 + mueff)
        self.cmu = min(1 - self.c1, 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff))
        self.damps = 1 + 2 * max(0.0, np.sqrt((mueff - 1) / (n + 1)) - 1) + self.cs
        self.chin = np.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n**2))
        self.lo = np.full(n, -np.inf) if lo is None else np.asarray(lo, float)
        self.hi = np.full(n, np.inf) if hi is None else np.asarray(hi, float)
        self.sigma_max = np.inf if not np.all(np.isfinite(self.hi - self.lo)) else float(np.max(self.hi - self.lo))
        self.mean, self.sigma = mean.copy(), float(sigma)
        self.C, self.pc, self.ps = np.eye(n), np.zeros(n), np.zeros(n)
        self.rng = np.random.default_rng(seed)
        self.gen = 0
        self._eig()

    def _eig(self):
        vals, self.B = np.linalg.eigh(self.C)
        self.D = np.sqrt(np.maximum(vals, 1e-20))

    def ask(self) -> np.ndarray:
        """``popsize`` samples (popsize, n), clipped to the box."""
        z = self.rng.normal(size=(self.lam, self.n))
        return np.clip(self.mean + self.sigma * (z @ (self.B * self.D).T), self.lo, self.hi)

    def tell(self, x: np.ndarray, f: np.ndarray) -> None:
        """Update from the samples ``x`` of :meth:`ask` and their costs ``f`` (lower is better; inf allowed)."""
        self.gen += 1
        y = (np.asarray(x, float) - self.mean) / self.sigma
        idx = np.argsort(np.where(np.isfinite(f), f, np.inf))[:self.mu]
        yw = self.w @ y[idx]
        self.mean = self.mean + self.sigma * yw
        cinv_sqrt = self.B @ np.diag(1 / self.D) @ self.B.T
        cs, cc, mueff = self.cs, self.cc, self.mueff
        self.ps = (1 - cs) * self.ps + np.sqrt(cs * (2 - cs) * mueff) * cinv_sqrt @ yw
        hsig = (np.linalg.norm(self.ps) / np.sqrt(1 - (1 - cs) ** (2 * self.gen)) / self.chin
                < 1.4 + 2 / (self.n + 1))
        self.pc = (1 - cc) * self.pc + hsig * np.sqrt(cc * (2 - cc) * mueff) * yw
        self.C = ((1 - self.c1 - self.cmu) * self.C
                  + self.c1 * (np.outer(self.pc, self.pc) + (1 - hsig) * cc * (2 - cc) * self.C)
                  + self.cmu * (y[idx].T * self.w) @ y[idx])
        self.sigma = min(self.sigma * np.exp((cs / self.damps) * (np.linalg.norm(self.ps) / self.chin - 1)),
                         self.sigma_max)
        self._eig()
