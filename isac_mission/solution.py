"""The Solution record and its files: ``solution.npz`` + ``summary.json`` (docs/design.md).

A Solution stores the decision variables (``q``, ``w``, ``Rs``), the Scenario it solved, and the
per-slot performance (``rates``, ``gains``, ``thresholds``) *recomputed from them* with the
scenario's channel model, so the arrays are self-consistent by construction: anyone recomputing
them from the file gets the same values.
"""

from __future__ import annotations

import dataclasses
import json
import math
import zipfile
import zlib
from pathlib import Path

import numpy as np

from . import outputs
from .errors import PlanFileError
from .model import channel, dynamics, vehicle
from .model.scenario import Scenario, from_jsonable, parse_scenario, to_jsonable

#: Relative tolerance of the constraint checks (power, beampattern gain) on stored solutions.
CONSTRAINT_RTOL = 1e-6
#: A plan that is its predicted PX4 flight: how close [m] its last point must be to the end
#: (PX4 approaches the last waypoint exponentially; the compiler requires 0.02 m by T), and the
#: relative slack of its acceleration (positions interpolated between the model's 20 ms steps).
FLOWN_END_TOL_M = 0.05
FLOWN_ACCEL_RTOL = 1e-3

_ARRAYS = ("q", "w", "Rs", "rates", "gains", "thresholds", "users", "targets", "alpha",
           "origin", "start_m", "end_m")
_SCALARS = ("altitude_m", "antennas", "spacing_wavelengths", "max_power_w", "ref_gain",
            "noise_w", "gamma", "slot_s", "max_speed_mps")


def _delegate(attr: str, doc: str) -> property:
    """A read-only Solution attribute that is the solved scenario's ``attr``."""
    def get(self: "Solution"):
        return getattr(self.scenario, attr)
    return property(get, doc=doc)


@dataclasses.dataclass(frozen=True)
class HoverOptima:
    """P1's optima: every location within placement's OPTIMA_RTOL of the best, best first.

    ``points_m`` ((x, y), ...) [m]; ``objectives`` their average weighted sum rates [bps/Hz].
    Symmetric layouts give both mirror images. Written to summary.json as ``extra.optima_m``
    and ``extra.optima_objective``.
    """

    points_m: tuple[tuple[float, float], ...]
    objectives: tuple[float, ...]


@dataclasses.dataclass(frozen=True, eq=False)
class Solution:
    """A planned hover point or trajectory with its beams, and the scenario it solved.

    Attributes
    ----------
    q : (N, 2) float [m]            UAV horizontal position per slot (east, north); N = 1 for hover
    w : (N, K, M) complex           information beams w_k[n]
    Rs : (N, M, M) complex          sensing covariances R_s[n] (Hermitian PSD)
    rates : (N, K) float [bps/Hz]   r_k[n] (eq. 8)
    gains : (N, J) float            beampattern gains a^H G a (eq. 9)
    thresholds : (N, J) float       Gamma d^2 (eq. 10a) for the enforced ``gamma``
    scenario : Scenario             what was solved (users, targets, radio, UAV, origin, ...)
    gamma : float                   threshold the design enforced (0 for comm-only; the achieved
                                    max-min gain / d^2 for sensing-only)
    slot_s : float [s]              T / N; T for a hover solution
    design, mode : str              e.g. ("isac", "mobile")
    history : tuple[float]          objective per outer iteration (avg weighted sum rate or,
                                    for sensing-only, the max-min gain / d^2)
    hover_optima : HoverOptima      P1's optima (hover solutions of the P1 search), else None
    diagnostics : dict              the planner's run record (timings, iteration logs, method),
                                    written as summary.json ``extra``; read it, never branch on it
    """

    q: np.ndarray
    w: np.ndarray
    Rs: np.ndarray
    rates: np.ndarray
    gains: np.ndarray
    thresholds: np.ndarray
    scenario: Scenario
    gamma: float
    slot_s: float
    design: str = "isac"
    mode: str = "hover"
    iterations: int = 0
    history: tuple = ()
    solve_s: float = 0.0
    feasible: bool = True
    hover_optima: HoverOptima | None = None
    diagnostics: dict = dataclasses.field(default_factory=dict)

    # ------------------------------------------------------------------ construction
    @classmethod
    def build(cls, scenario: Scenario, q: np.ndarray, w: np.ndarray, Rs: np.ndarray, *,
              design: str, mode: str, gamma: float | None = None, slot_s: float | None = None,
              iterations: int = 0, history: list[float] | tuple = (), solve_s: float = 0.0,
              feasible: bool = True, hover_optima: HoverOptima | None = None,
              diagnostics: dict | None = None) -> "Solution":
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
                  scenario=scenario, gamma=g, slot_s=float(slot_s), design=design, mode=mode,
                  iterations=int(iterations), history=tuple(float(x) for x in history),
                  solve_s=float(solve_s), feasible=bool(feasible), hover_optima=hover_optima,
                  diagnostics=dict(diagnostics or {}))
        rates, gains, thresholds = sol.recompute()
        return dataclasses.replace(sol, rates=rates, gains=gains, thresholds=thresholds)

    # ------------------------------------------------------------------ the scenario's values
    users = _delegate("users_m", "(K, 2) user positions [m]")
    targets = _delegate("targets_m", "(J, 2) sensing points [m]")
    alpha = _delegate("alpha", "(K,) rate weights")
    start_m = _delegate("start_m", "(2,) q^I [m]")
    end_m = _delegate("end_m", "(2,) q^F [m]")
    altitude_m = _delegate("altitude_m", "H [m]")
    antennas = _delegate("antennas", "M")
    spacing_wavelengths = _delegate("spacing_wavelengths", "d / lambda")
    max_power_w = _delegate("max_power_w", "P_max [W]")
    ref_gain = _delegate("ref_gain", "beta (linear)")
    noise_w = _delegate("noise_w", "sigma^2 [W]")
    max_speed_mps = _delegate("max_speed_mps", "V~max [m/s]")
    max_accel_mps2 = _delegate("max_accel_mps2", "acceleration limit [m/s^2] (None: kinematic)")

    @property
    def origin(self) -> np.ndarray:
        """[lat_deg, lon_deg, alt_amsl_m] of local (0, 0)."""
        return np.asarray(self.scenario.origin, dtype=float)

    @property
    def extra(self) -> dict:
        """summary.json ``extra``: the diagnostics, plus the hover optima when there are any."""
        if self.hover_optima is None:
            return self.diagnostics
        return {"optima_m": [list(p) for p in self.hover_optima.points_m],
                "optima_objective": list(self.hover_optima.objectives), **self.diagnostics}

    @property
    def hover_points_m(self) -> list[np.ndarray]:
        """The hover optima (best first), or the hover location itself."""
        if self.hover_optima is not None and self.hover_optima.points_m:
            return [np.asarray(p, dtype=float) for p in self.hover_optima.points_m]
        return [self.q[0].astype(float)]

    # ------------------------------------------------------------------ derived values
    @property
    def N(self) -> int:  # noqa: N802
        return int(self.q.shape[0])

    K = _delegate("K", "number of users")
    J = _delegate("J", "number of sensing points")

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
        """(rates, gains, thresholds) recomputed from q, w, Rs with the scenario's channel."""
        return self.evaluate(self.q, self.w, self.Rs)

    def evaluate(self, q: np.ndarray, w: np.ndarray, Rs: np.ndarray,
                 altitude_m: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rates, gains, thresholds) of beams ``w``, ``Rs`` with the UAV at ``q`` (and
        ``altitude_m``, default H): what :meth:`recompute` does for the planned positions."""
        ch = self.scenario.channel if altitude_m is None else \
            self.scenario.channel.at_altitude(altitude_m)
        return ch.evaluate(q, w, Rs, self.gamma)

    def violations(self, rtol: float = CONSTRAINT_RTOL, speed_rtol: float = 1e-6) -> list[str]:
        """Constraints that do not hold, recomputed from q, w and Rs (empty list = all hold).

        Checks power (eq. 10b/14b), beampattern gains (10a/14a), R_s PSD, and for mobile
        solutions the endpoints (11, 12), the speed limit (13) and, when ``max_accel_mps2`` is
        set, the acceleration limit with rest at both ends (:mod:`dynamics`), at ``slot_s``; for
        a plan that is its predicted PX4 flight, PX4's limits (:meth:`_px4_flight_violations`).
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
            if self.diagnostics.get("flown_as") == "px4-mission-model":
                out += self._px4_flight_violations(speed_rtol)
                return out
            if not np.allclose(self.q[-1], self.end_m, atol=1e-6):
                out.append(f"q[N] = {self.q[-1]} is not the end {self.end_m}")
            for lim in vehicle.limits(self.max_speed_mps, self.slot_s, self.max_accel_mps2):
                out += lim.violations(self.q, speed_rtol)
        return out

    def _px4_flight_violations(self, rtol: float) -> list[str]:
        """A plan that is its predicted PX4 flight (flight/compiler.fly_as_planned): the same
        limits as any dynamics-aware plan, recomputed from q at slot_s (speed, acceleration
        norm <= max_accel_mps2 with rest at both ends: PX4 is set to MPC_ACC_HOR =
        max_accel_mps2 / sqrt(2) per axis), with :data:`FLOWN_ACCEL_RTOL` of slack, and the last
        point within :data:`FLOWN_END_TOL_M` of the end."""
        out = dynamics.violations(self.q, self.slot_s, self.max_speed_mps * (1 + rtol),
                                  self.max_accel_mps2, FLOWN_ACCEL_RTOL)
        gap = float(np.linalg.norm(self.q[-1] - self.end_m))
        if gap > FLOWN_END_TOL_M:
            out.append(f"q[N] = {self.q[-1]} is {gap:.3f} m from the end {self.end_m}")
        return out

    # ------------------------------------------------------------------ files
    def summary(self) -> dict:
        """The summary.json content (docs/design.md)."""
        return {
            "design": self.design,
            "mode": self.mode,
            "avg_weighted_sum_rate": self.avg_weighted_sum_rate,
            "iterations": self.iterations,
            "history": list(self.history),
            "solve_s": self.solve_s,
            "feasible": self.feasible,
            "scenario": self.scenario.to_dict(),
            **({"extra": to_jsonable(self.extra)} if self.extra else {}),
        }

    def save(self, directory: str | Path) -> Path:
        """Write ``solution.npz`` and ``summary.json`` into ``directory`` (created if needed)."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        arrays.update({name: np.asarray(getattr(self, name)) for name in _SCALARS})
        if "plan_q" in self.diagnostics:      # a beam schedule: the optimiser's trajectory
            arrays["plan_q"] = np.asarray(self.diagnostics["plan_q"], dtype=float)
            arrays["plan_slot_s"] = np.asarray(float(self.diagnostics["plan_slot_s"]))
            arrays["sub_slots"] = np.asarray(int(self.diagnostics["sub_slots"]))
        # NaN = the paper's kinematic model (no acceleration limit)
        arrays["max_accel_mps2"] = np.asarray(np.nan if self.max_accel_mps2 is None
                                              else self.max_accel_mps2)
        # each file atomically (temporary name, fsync, rename: isac_mission.outputs)
        with outputs.atomic_path(d / "solution.npz") as tmp:
            np.savez(tmp, **arrays)
        outputs.write_text(d / "summary.json",
                           json.dumps(self.summary(), indent=2, sort_keys=True) + "\n")
        return d

    @classmethod
    def load(cls, directory: str | Path) -> "Solution":
        """Read a Solution written by :meth:`save`.

        The scenario is re-validated from summary.json's ``scenario`` tables; the arrays and
        scalars of solution.npz (what the beams were computed for) take precedence over them.

        Raises
        ------
        PlanFileError
            a file missing, truncated or not what :meth:`save` writes (an array missing, of the
            wrong shape or not finite; a summary key missing), naming the file and the array or key.
        ScenarioError
            summary.json's scenario tables are invalid (naming the field).
        """
        d = Path(directory)
        summary, arr, sca, acc = _read_files(d)
        sc = dataclasses.replace(
            parse_scenario(from_jsonable(summary["scenario"]), where=f"{d / 'summary.json'}: scenario"),
            users_m=arr["users"], targets_m=arr["targets"], alpha=arr["alpha"],
            origin=tuple(float(x) for x in arr["origin"]), start_m=arr["start_m"],
            end_m=arr["end_m"], altitude_m=sca["altitude_m"], antennas=int(sca["antennas"]),
            spacing_wavelengths=sca["spacing_wavelengths"], max_power_w=sca["max_power_w"],
            ref_gain=sca["ref_gain"], noise_w=sca["noise_w"], max_speed_mps=sca["max_speed_mps"],
            max_accel_mps2=None if math.isnan(acc) else float(acc))
        extra = dict(summary.get("extra", {}))
        optima = None
        if "optima_m" in extra:
            try:
                optima = HoverOptima(
                    points_m=tuple(tuple(float(c) for c in p) for p in extra.pop("optima_m")),
                    objectives=tuple(float(v) for v in extra.pop("optima_objective", ())))
            except (TypeError, ValueError):
                raise PlanFileError(f"{d / 'summary.json'}: extra.optima_m: must be a list of "
                                    f"[x, y] points; re-run `isac-mission plan` into {d}") from None
        return cls(q=arr["q"], w=arr["w"], Rs=arr["Rs"], rates=arr["rates"], gains=arr["gains"],
                   thresholds=arr["thresholds"], scenario=sc, gamma=sca["gamma"],
                   slot_s=sca["slot_s"], design=summary["design"], mode=summary["mode"],
                   iterations=int(summary["iterations"]), history=tuple(summary["history"]),
                   solve_s=float(summary["solve_s"]), feasible=bool(summary["feasible"]),
                   hover_optima=optima, diagnostics=extra)


def _read_files(d: Path) -> tuple[dict, dict, dict, float]:
    """summary.json and solution.npz of a plan folder, checked against what :meth:`Solution.save`
    writes (:class:`PlanFileError` naming the file and the array or key otherwise), so that a
    truncated or hand-edited file fails here in one line rather than as a traceback later."""
    hint = f"re-run `isac-mission plan` into {d}"
    sp, npz = d / "summary.json", d / "solution.npz"
    try:
        summary = json.loads(sp.read_text(encoding="utf-8"))
    except OSError as exc:
        raise PlanFileError(f"{sp}: cannot read ({exc.strerror or exc}); {hint}") from None
    except ValueError as exc:       # JSONDecodeError, UnicodeDecodeError
        raise PlanFileError(f"{sp}: not JSON ({exc}); {hint}") from None
    if not isinstance(summary, dict):
        raise PlanFileError(f"{sp}: must be a JSON object; {hint}")
    for key, kind in (("scenario", dict), ("design", str), ("mode", str), ("iterations", int),
                      ("history", list), ("solve_s", (int, float)), ("feasible", bool)):
        if key not in summary:
            raise PlanFileError(f"{sp}: {key}: missing; {hint}")
        if not isinstance(summary[key], kind):
            raise PlanFileError(f"{sp}: {key}: has the wrong type ({type(summary[key]).__name__}); {hint}")
    if summary["mode"] not in ("hover", "mobile"):
        raise PlanFileError(f"{sp}: mode: must be hover or mobile, got {str(summary['mode'])[:40]!r}")
    if not isinstance(summary.get("extra", {}), dict):
        raise PlanFileError(f"{sp}: extra: must be a JSON object; {hint}")
    try:
        with np.load(npz) as z:
            missing = [name for name in _ARRAYS + _SCALARS if name not in z.files]
            if missing:
                raise PlanFileError(f"{npz}: {', '.join(missing)}: missing; {hint}")
            arr = {name: z[name] for name in _ARRAYS}
            raw = {name: z[name] for name in _SCALARS}
            acc_raw = z["max_accel_mps2"] if "max_accel_mps2" in z.files else np.asarray(math.nan)
    except PlanFileError:
        raise
    except OSError as exc:
        raise PlanFileError(f"{npz}: cannot read ({exc.strerror or exc}); {hint}") from None
    except (ValueError, EOFError, zipfile.BadZipFile, zlib.error, KeyError) as exc:
        # truncated (not a zip, a member cut short), object arrays (pickles are never loaded)
        raise PlanFileError(f"{npz}: not a complete solution file ({type(exc).__name__}: "
                            f"{str(exc)[:120]}); {hint}") from None
    sca = {}
    for name, v in raw.items():
        if v.shape != () or v.dtype.kind not in "biuf" or not math.isfinite(float(v)):
            raise PlanFileError(f"{npz}: {name}: must be a finite number; {hint}")
        sca[name] = v.item()
    if acc_raw.shape != () or acc_raw.dtype.kind not in "biuf":
        raise PlanFileError(f"{npz}: max_accel_mps2: must be a number (NaN = none); {hint}")
    acc = float(acc_raw)
    if sca["antennas"] != int(sca["antennas"]) or sca["antennas"] < 1:
        raise PlanFileError(f"{npz}: antennas: must be an integer >= 1; {hint}")
    # sizes from q, users and targets; M from the antennas scalar
    size = {"M": int(sca["antennas"]), 2: 2, 3: 3}
    for sym, name in (("N", "q"), ("K", "users"), ("J", "targets")):
        a = arr[name]
        if a.ndim != 2 or a.shape[0] < 1:
            raise PlanFileError(f"{npz}: {name}: has shape {a.shape}, expected ({sym}, 2) with "
                                f"{sym} >= 1; {hint}")
        size[sym] = a.shape[0]
    shapes = {"q": ("N", 2), "w": ("N", "K", "M"), "Rs": ("N", "M", "M"), "rates": ("N", "K"),
              "gains": ("N", "J"), "thresholds": ("N", "J"), "users": ("K", 2),
              "targets": ("J", 2), "alpha": ("K",), "origin": (3,), "start_m": (2,), "end_m": (2,)}
    for name, symbols in shapes.items():
        a = arr[name]
        if a.shape != tuple(size[x] for x in symbols):
            want = ", ".join(str(x) for x in symbols)
            got = ", ".join(str(x) for x in a.shape)
            raise PlanFileError(f"{npz}: {name}: has shape ({got}), expected ({want}) with "
                                f"N = {size['N']}, K = {size['K']}, J = {size['J']}, M = {size['M']}; {hint}")
        if a.dtype.kind not in "biufc" or not np.all(np.isfinite(a)):
            raise PlanFileError(f"{npz}: {name}: must hold finite numbers; {hint}")
    return summary, arr, sca, acc
