"""Intrinsic spectral point descriptors: WKS and HKS (pure numpy, from an eigenbasis).

Both are functions of the squared eigenvectors weighted by a spectral filter,
so they are isometry-invariant, and therefore blind to left-right
reflections: WKS(x) = WKS(sym(x)). Use them for axiomatic baselines or as
network inputs together with something orientation-aware.

The automatic energy / time grids follow the conventions of pyFM
(``pyFM.signatures``), so that descriptors and baselines are comparable with
it:

* WKS (Aubry et al. 2011): log-energies ``e`` evenly spaced on
  ``[log mu_1 + 2 sigma, log mu_max - 2 sigma]`` with
  ``sigma = 7 (log mu_max - log mu_1) / n_e``, ``mu_1`` the first non-zero
  eigenvalue; filter ``exp(-(e - log mu_j)^2 / (2 sigma^2))``; each column
  divided by the sum of its filter (``scaled``).
* HKS (Sun et al. 2009): times geometrically spaced on
  ``[4 ln 10 / mu_max, 4 ln 10 / mu_1]``; filter ``exp(-t mu_j)``; each
  column divided by the sum of its filter (``scaled``).

Eigenpairs whose eigenvalue is below ``1e-8 * max`` (the constants) are
dropped from the WKS sum, as pyFM does.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

__all__ = ["wks_energies", "wks_from_eig", "wks", "hks_times", "hks_from_eig", "hks"]


def _nonconstant(evals: np.ndarray, evecs: np.ndarray):
    ev = np.abs(np.asarray(evals, dtype=np.float64).ravel())
    order = np.argsort(ev, kind="stable")
    ev, phi = ev[order], np.asarray(evecs, dtype=np.float64)[:, order]
    keep = ev > 1e-8 * ev.max()
    return ev[keep], phi[:, keep]


def wks_energies(evals: np.ndarray, n_energies: int):
    """The automatic WKS log-energy grid ``(n_energies,)`` and its ``sigma`` (see module docstring)."""
    ev = np.sort(np.abs(np.asarray(evals, dtype=np.float64).ravel()))
    if len(ev) < 3:
        raise ValueError(f"WKS needs at least 3 eigenpairs, got {len(ev)}")
    e_min, e_max = np.log(ev[1]), np.log(ev[-1])
    sigma = 7.0 * (e_max - e_min) / n_energies
    return np.linspace(e_min + 2 * sigma, e_max - 2 * sigma, n_energies), float(sigma)


def wks_from_eig(
    evals: np.ndarray,
    evecs: np.ndarray,
    n_energies: int = 100,
    energies: Optional[np.ndarray] = None,
    sigma: Optional[float] = None,
    scaled: bool = True,
) -> np.ndarray:
    """Wave kernel signature ``(n, n_energies) float64``.

    Args:
      evals: ``(k,)`` Laplace-Beltrami eigenvalues (the first ~0).
      evecs: ``(n, k)`` mass-orthonormal eigenvectors.
      n_energies: number of energies (ignored if ``energies`` is given).
      energies: log-energies; default :func:`wks_energies`.
      sigma: filter width in log-energy; default from :func:`wks_energies`.
      scaled: divide each column by the sum of its filter coefficients.
    """
    if energies is None or sigma is None:
        e_auto, s_auto = wks_energies(evals, n_energies)
        energies = e_auto if energies is None else np.asarray(energies, dtype=np.float64)
        sigma = s_auto if sigma is None else float(sigma)
    if not sigma > 0:
        raise ValueError(f"sigma must be positive, got {sigma}")
    ev, phi = _nonconstant(evals, evecs)
    coefs = np.exp(-((np.asarray(energies)[:, None] - np.log(ev)[None, :]) ** 2) / (2.0 * sigma**2))  # (E, k)
    out = (phi**2) @ coefs.T  # (n, E)
    if scaled:
        out = out / coefs.sum(axis=1)[None, :]
    return out


def wks(basis, n_energies: int = 100, scaled: bool = True) -> np.ndarray:
    """WKS ``(n, n_energies)`` of a :class:`dfmjax.spectral.Basis`."""
    return wks_from_eig(basis.evals, basis.evecs, n_energies, scaled=scaled)


def hks_times(evals: np.ndarray, n_times: int) -> np.ndarray:
    """The automatic HKS time grid ``(n_times,)``: geometric on ``[4 ln10 / mu_max, 4 ln10 / mu_1]``."""
    ev = np.sort(np.abs(np.asarray(evals, dtype=np.float64).ravel()))
    return np.geomspace(4 * np.log(10) / ev[-1], 4 * np.log(10) / ev[1], n_times)


def hks_from_eig(
    evals: np.ndarray, evecs: np.ndarray, n_times: int = 100, times: Optional[np.ndarray] = None, scaled: bool = True
) -> np.ndarray:
    """Heat kernel signature ``(n, n_times) float64`` (all eigenpairs, constants included, as in pyFM)."""
    ev = np.abs(np.asarray(evals, dtype=np.float64).ravel())
    t = hks_times(evals, n_times) if times is None else np.asarray(times, dtype=np.float64)
    coefs = np.exp(-np.outer(t, ev))  # (T, k)
    out = (np.asarray(evecs, dtype=np.float64) ** 2) @ coefs.T
    if scaled:
        out = out / coefs.sum(axis=1)[None, :]
    return out


def hks(basis, n_times: int = 100, scaled: bool = True) -> np.ndarray:
    """HKS ``(n, n_times)`` of a :class:`dfmjax.spectral.Basis`."""
    return hks_from_eig(basis.evals, basis.evecs, n_times, scaled=scaled)
