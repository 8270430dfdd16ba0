"""The Solution record and its files: ``solution.npz`` + ``summary.json`` (DESIGN.md schema).

A Solution stores the decision variables (``q``, ``w``, ``Rs``) and the per-slot performance
(``rates``, ``gains``, ``thresholds``) *recomputed from them* with :mod:`channel`, so the arrays
are self-consistent by construction: anyone recomputing them from the file gets the same values.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from .model import channel
from .model.scenario import Scenario, to_jsonable

#: Relative tolerance of the constraint checks (power, beampattern gain) on stored solutions.
CONSTRAINT_RTOL = 1e-6

_ARRAYS = ("q", "w", "Rs", "rates", "gains", "thresholds", "users", "targets", "alpha",
           "origin", "start_m", "end_m")
_SCALARS = ("altitude_m", "antennas", "spacing_wavelengths", "max_power_w", "ref_gain",
            "noise_w", "gamma", "slot_s", "max_speed_mps")


@dataclasses.dataclass(frozen=True, eq=False)
class Solution:
    """A planned hover point or trajectory with its beams.

    Attributes
    ----------
    q : (N, 2) float [m]            UAV horizontal position per slot (east, north); N = 1 for hover
    w : (N, K, M) complex           information beams w_k[n]
    Rs : (N, M, M) complex          sensing covariances R_s[n] (Hermitian PSD)
    rates : (N, K) float [bps/Hz]   r_k[n] (eq. 8)
    gains : (N, J) float            beampattern gains a^H G a (eq. 9)
    thresholds : (N, J) float       Gamma d^2 (eq. 10a) for the enforced ``gamma``
    gamma : float                   threshold the design enforced (0 for comm-only; the achieved
                                    max-min gain / d^2 for sensing-only)
    slot_s : float [s]              T / N; T for a hover solution
    design, mode : str              e.g. ("isac", "mobile")
    history : list[float]           objective per outer iteration (avg weighted sum rate or,
                                    for sensing-only, the max-min gain / d^2)
    """

    q: np.ndarray
    w: np.ndarray
    Rs: np.ndarray
    rates: np.ndarray
    gains: np.ndarray
    thresholds: np.ndarray
    users: np.ndarray
    targets: np.ndarray
    alpha: np.ndarray
    origin: np.ndarray
    start_m: np.ndarray
    end_m: np.ndarray
    altitude_m: float
    antennas: int
    spacing_wavelengths: float
    max_power_w: float
    ref_gain: float
    noise_w: float
    gamma: float
    slot_s: float
    max_speed_mps: float
    design: str = "isac"
    mode: str = "hover"
    iterations: int = 0
    history: tuple = ()
    solve_s: float = 0.0
    feasible: bool = True
    scenario: dict = dataclasses.field(default_factory=dict)
    extra: dict = dataclasses.field(default_factory=dict)

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(cls, scenario: Scenario, q: np.ndarray, w: np.ndarray, Rs: np.ndarray, *,
              design: str, mode: str, gamma: float | None = None, slot_s: float | None = None,
              iterations: int = 0, history: list[float] | tuple = (), solve_s: float = 0.0,
              feasible: bool = True, extra: dict | None = None) -> "Solution":
        """Assemble a Solution, computing rates, gains and thresholds from ``q``, ``w``, ``Rs``."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        w = np.asarray(w, dtype=complex).reshape(q.shape[0], scenario.K, scenario.M)
        Rs = np.asarray(Rs, dtype=complex).reshape(q.shape[0], scenario.M, scenario.M)
        Rs = 0.5 * (Rs + np.conj(np.swapaxes(Rs, -1, -2)))
        g = scenario.gamma if gamma is None else float(gamma)
        if slot_s is None:
            slot_s = scenario.duration_s if q.shape[0] == 1 else scenario.slot_s
        empty = np.empty((q.shape[0], 0))
        sol = cls(q=q, w=w, Rs=Rs, rates=empty, gains=empty, thresholds=empty,
                   users=scenario.users_m.copy(), targets=scenario.targets_m.copy(),
                   alpha=scenario.alpha.copy(), origin=np.asarray(scenario.origin, dtype=float),
                   start_m=scenario.start_m.copy(), end_m=scenario.end_m.copy(),
                   altitude_m=scenario.altitude_m, antennas=scenario.M,
                   spacing_wavelengths=scenario.spacing_wavelengths,
                   max_power_w=scenario.max_power_w, ref_gain=scenario.ref_gain,
                   noise_w=scenario.noise_w, gamma=g, slot_s=float(slot_s),
                   max_speed_mps=scenario.max_speed_mps, design=design, mode=mode,
                   iterations=int(iterations), history=tuple(float(x) for x in history),
                   solve_s=float(solve_s), feasible=bool(feasible), scenario=scenario.to_dict(),
                   extra=dict(extra or {}))
        rates, gains, thresholds = sol.recompute()
        return dataclasses.replace(sol, rates=rates, gains=gains, thresholds=thresholds)

    # ------------------------------------------------------------------ derived values
    @property
    def N(self) -> int:  # noqa: N802
        return int(self.q.shape[0])

    @property
    def K(self) -> int:  # noqa: N802
        return int(self.users.shape[0])

    @property
    def J(self) -> int:  # noqa: N802
        return int(self.targets.shape[0])

    @property
    def weighted_sum_rates(self) -> np.ndarray:
        """sum_k alpha_k r_k[n] per slot, (N,) [bps/Hz]."""
        return self.rates @ self.alpha

    @property
    def avg_weighted_sum_rate(self) -> float:
        """(1/N) sum_n sum_k alpha_k r_k[n] [bps/Hz], the objective of P1 / P2."""
        return float(np.mean(self.weighted_sum_rates))

    @property
    def power_w(self) -> np.ndarray:
        """Transmit power per slot (eq. 2), (N,) [W]."""
        return channel.transmit_power(self.w, self.Rs)

    def recompute(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rates, gains, thresholds) recomputed from q, w, Rs with :mod:`channel`."""
        h = channel.channels(self.q, self.users, self.antennas, self.spacing_wavelengths,
                             self.altitude_m, self.ref_gain)
        a = channel.steering(self.q, self.targets, self.antennas, self.spacing_wavelengths,
                             self.altitude_m)
        return (channel.rates(h, self.w, self.Rs, self.noise_w),
                channel.beampattern_gains(a, self.w, self.Rs),
                channel.sensing_thresholds(self.q, self.targets, self.altitude_m, self.gamma))

    def violations(self, rtol: float = CONSTRAINT_RTOL, speed_rtol: float = 1e-6) -> list[str]:
        """Constraints that do not hold, recomputed from q, w and Rs (empty list = all hold).

        Checks power (eq. 10b/14b), beampattern gains (10a/14a), R_s PSD, and for mobile
        solutions the endpoints (11, 12) and the speed limit (13).
        """
        out = []
        p = self.power_w
        bad = np.flatnonzero(p > self.max_power_w * (1 + rtol))
        out += [f"slot {n}: power {p[n]:.9g} W > P_max {self.max_power_w:g} W" for n in bad]
        _, gains, thr = self.recompute()
        n_bad, j_bad = np.nonzero(gains < thr * (1 - rtol))
        out += [f"slot {n}: gain at point {j} is {gains[n, j]:.6g} < {thr[n, j]:.6g}"
                for n, j in zip(n_bad, j_bad)]
        eig_min = np.linalg.eigvalsh(self.Rs).min(axis=-1)
        tr = np.trace(self.Rs, axis1=-2, axis2=-1).real
        for n in np.flatnonzero(eig_min < -1e-9 * np.maximum(tr, 1e-30)):
            out.append(f"slot {n}: R_s not PSD (min eigenvalue {eig_min[n]:.3g})")
        if self.mode == "mobile" and self.N > 1:
            if not np.allclose(self.q[0], self.start_m, atol=1e-6):
                out.append(f"q[1] = {self.q[0]} is not the start {self.start_m}")
            if not np.allclose(self.q[-1], self.end_m, atol=1e-6):
                out.append(f"q[N] = {self.q[-1]} is not the end {self.end_m}")
            step = np.linalg.norm(np.diff(self.q, axis=0), axis=1)
            vmax = self.max_speed_mps * self.slot_s
            for n in np.flatnonzero(step > vmax * (1 + speed_rtol)):
                out.append(f"step {n}->{n + 1}: {step[n]:.6g} m > V_max dt = {vmax:.6g} m")
        return out

    # ------------------------------------------------------------------ files
    def summary(self) -> dict:
        """The summary.json content (DESIGN.md)."""
        return {
            "design": self.design,
            "mode": self.mode,
            "avg_weighted_sum_rate": self.avg_weighted_sum_rate,
            "iterations": self.iterations,
            "history": list(self.history),
            "solve_s": self.solve_s,
            "feasible": self.feasible,
            "scenario": self.scenario,
            **({"extra": to_jsonable(self.extra)} if self.extra else {}),
        }

    def save(self, directory: str | Path) -> Path:
        """Write ``solution.npz`` and ``summary.json`` into ``directory`` (created if needed)."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        arrays.update({name: np.asarray(getattr(self, name)) for name in _SCALARS})
        np.savez(d / "solution.npz", **arrays)
        (d / "summary.json").write_text(json.dumps(self.summary(), indent=2, sort_keys=True) + "\n")
        return d

    @classmethod
    def load(cls, directory: str | Path) -> "Solution":
        """Read a Solution written by :meth:`save`."""
        d = Path(directory)
        with np.load(d / "solution.npz") as z:
            kw: dict[str, Any] = {name: z[name] for name in _ARRAYS}
            for name in _SCALARS:
                kw[name] = z[name].item()
        kw["antennas"] = int(kw["antennas"])
        summary = json.loads((d / "summary.json").read_text())
        return cls(**kw, design=summary["design"], mode=summary["mode"],
                   iterations=int(summary["iterations"]), history=tuple(summary["history"]),
                   solve_s=float(summary["solve_s"]), feasible=bool(summary["feasible"]),
                   scenario=summary["scenario"], extra=summary.get("extra", {}))
