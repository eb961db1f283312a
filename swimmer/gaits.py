"""Gaits: closed shape trajectories alpha(tau), tau in [0, 2 pi), with their derivatives d alpha / d tau.

Physical time enters only through the frequency f: t = tau / (2 pi f), so alpha_dot = 2 pi f d alpha/d tau.
The library (REFERENCE.md section 5):
- circle: ccw alpha = c + a (cos(tau + phi), sin(tau + phi)); cw alpha = c + a (sin(tau + phi), cos(tau + phi));
- figure-eight (sysplotter's family): alpha = R(45 deg) [a (1 - cos 2 tau) sign(tau - pi), -a sin 2 tau];
- butterfly: a Fourier series in (tau + pi) with the published coefficients;
- Fourier: alpha_i = sum_n A_in cos(n (tau + shift)) + B_in sin(n (tau + shift));
- sampled: a periodic cubic spline through samples of one cycle (e.g. from a CSV file).
Every gait is a small immutable object with ``shape(tau)`` and ``shape_rate(tau)``, vectorised over tau.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TWO_PI = 2.0 * np.pi
JOINT_LIMIT = np.pi
DIRECTIONS = ("cw", "ccw")  # a circle's sense in shape space


class Gait:
    """A closed loop in shape space, period 2 pi in the gait phase tau."""

    name = "gait"

    def shape(self, tau):  # (..., 2)
        raise NotImplementedError

    def shape_rate(self, tau):  # d alpha / d tau, (..., 2)
        raise NotImplementedError

    def describe(self) -> dict:
        return {"gait": self.name}

    def validate(self, n_samples: int = 720):
        """Refuse gaits whose joint angles leave (-pi, pi) or are not finite."""
        alpha = self.shape(np.linspace(0.0, TWO_PI, n_samples, endpoint=False))
        if not np.all(np.isfinite(alpha)):
            raise ValueError(f"{self.name} gait: joint angles are not finite")
        worst = float(np.max(np.abs(alpha)))
        if worst >= JOINT_LIMIT:
            raise ValueError(f"{self.name} gait: joint angles reach {worst:.3f} rad; allowed range is (-pi, pi)")
        return self


def _check_amplitude(amplitude):
    if not (np.isfinite(amplitude) and amplitude > 0):
        raise ValueError(f"gait amplitude must be a positive finite number of radians, got {amplitude!r}")


@dataclass(frozen=True)
class Circle(Gait):
    amplitude: float = 1.0
    centre: tuple[float, float] = (0.0, 0.0)
    direction: str = "ccw"  # 'ccw' or 'cw'
    phase: float = 0.0
    name = "circle"

    def __post_init__(self):
        _check_amplitude(self.amplitude)
        if self.direction not in DIRECTIONS:
            raise ValueError(f"circle direction must be 'cw' or 'ccw', got {self.direction!r}")
        self.validate()

    def _cs(self, tau):
        p = np.asarray(tau, float) + self.phase
        c, s = np.cos(p), np.sin(p)
        return (c, s) if self.direction == "ccw" else (s, c)

    def shape(self, tau):
        u, v = self._cs(tau)
        return np.stack([self.centre[0] + self.amplitude * u, self.centre[1] + self.amplitude * v], -1)

    def shape_rate(self, tau):
        p = np.asarray(tau, float) + self.phase
        du, dv = (-np.sin(p), np.cos(p)) if self.direction == "ccw" else (np.cos(p), -np.sin(p))
        return np.stack([self.amplitude * du, self.amplitude * dv], -1)

    def describe(self):
        return {"gait": self.name, "amplitude": self.amplitude, "centre": list(self.centre),
                "direction": self.direction, "phase": self.phase}


@dataclass(frozen=True)
class FigureEight(Gait):
    """Two lobes along alpha1 = alpha2, traversed in opposite senses (turning in place)."""

    amplitude: float = 1.0
    name = "figure8"

    def __post_init__(self):
        _check_amplitude(self.amplitude)
        self.validate()

    _R45 = np.array([[np.cos(np.pi / 4), -np.sin(np.pi / 4)], [np.sin(np.pi / 4), np.cos(np.pi / 4)]])

    def shape(self, tau):
        tau = np.asarray(tau, float) % TWO_PI
        u = self.amplitude * (1.0 - np.cos(2 * tau)) * np.sign(tau - np.pi)
        v = -self.amplitude * np.sin(2 * tau)
        return np.stack([u, v], -1) @ self._R45.T

    def shape_rate(self, tau):
        tau = np.asarray(tau, float) % TWO_PI
        du = self.amplitude * 2 * np.sin(2 * tau) * np.sign(tau - np.pi)
        dv = -self.amplitude * 2 * np.cos(2 * tau)
        return np.stack([du, dv], -1) @ self._R45.T

    def describe(self):
        return {"gait": self.name, "amplitude": self.amplitude}


@dataclass(frozen=True)
class Fourier(Gait):
    """alpha_i(tau) = sum_n A[i, n] cos(n (tau + shift)) + B[i, n] sin(n (tau + shift)); A, B of shape (2, n_max+1)."""

    cos_coefficients: tuple = ((0.0, 1.0), (0.0, 0.0))
    sin_coefficients: tuple = ((0.0, 0.0), (0.0, 1.0))
    shift: float = 0.0
    scale: float = 1.0
    name = "fourier"

    def __post_init__(self):
        a, b = np.asarray(self.cos_coefficients, float), np.asarray(self.sin_coefficients, float)
        if a.ndim != 2 or a.shape[0] != 2 or a.shape != b.shape:
            raise ValueError("Fourier gait: cos and sin coefficients must both have shape (2, n_harmonics + 1)")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.isfinite(self.scale) and self.scale > 0):
            raise ValueError("Fourier gait: coefficients must be finite and the scale positive")
        self.validate()

    def _arrays(self):
        a = self.scale * np.asarray(self.cos_coefficients, float)
        b = self.scale * np.asarray(self.sin_coefficients, float)
        return a, b, np.arange(a.shape[1])

    def shape(self, tau):
        a, b, n = self._arrays()
        p = (np.asarray(tau, float)[..., None] + self.shift) * n  # (..., n)
        return np.cos(p) @ a.T + np.sin(p) @ b.T

    def shape_rate(self, tau):
        a, b, n = self._arrays()
        p = (np.asarray(tau, float)[..., None] + self.shift) * n
        return (-np.sin(p) * n) @ a.T + (np.cos(p) * n) @ b.T

    def describe(self):
        return {"gait": self.name, "cos_coefficients": np.asarray(self.cos_coefficients).tolist(),
                "sin_coefficients": np.asarray(self.sin_coefficients).tolist(), "shift": self.shift,
                "scale": self.scale}


_BUTTERFLY_A = (0.0, 1.0908, 0.0, -0.2508, 0.0, -0.18)
_BUTTERFLY_B = (0.0, 1.052, 0.0, 0.0859, 0.0, 0.0)


def butterfly(scale: float = 1.0) -> Fourier:
    """The butterfly gait of REFERENCE.md section 5 (A_1 = A_2, B_1 = -B_2, phase tau + pi); ``scale`` multiplies it."""
    g = Fourier(cos_coefficients=(_BUTTERFLY_A, _BUTTERFLY_A),
                sin_coefficients=(_BUTTERFLY_B, tuple(-x for x in _BUTTERFLY_B)), shift=np.pi, scale=scale)
    object.__setattr__(g, "name", "butterfly")
    return g


@dataclass(frozen=True)
class Sampled(Gait):
    """A periodic cubic spline through samples alpha_k at tau_k = 2 pi k / n (one cycle, last != first)."""

    samples: tuple = field(default=())
    name = "sampled"

    def __post_init__(self):
        s = np.asarray(self.samples, float)
        if s.ndim != 2 or s.shape[1] != 2 or s.shape[0] < 4:
            raise ValueError("sampled gait: need at least 4 samples of (alpha1, alpha2)")
        if not np.all(np.isfinite(s)):
            raise ValueError("sampled gait: samples must be finite")
        from scipy.interpolate import CubicSpline  # here: scipy.interpolate is 1.2 s of every CLI start

        closed = np.vstack([s, s[:1]])
        tau = np.linspace(0.0, TWO_PI, len(closed))
        object.__setattr__(self, "_spline", CubicSpline(tau, closed, bc_type="periodic", axis=0))
        self.validate()

    def shape(self, tau):
        return self._spline(np.asarray(tau, float) % TWO_PI)

    def shape_rate(self, tau):
        return self._spline(np.asarray(tau, float) % TWO_PI, 1)

    @classmethod
    def from_csv(cls, path):
        """Read a CSV with columns alpha1, alpha2 (radians), one row per equally spaced phase sample."""
        path = Path(path)
        try:
            data = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
        except (OSError, ValueError) as err:
            raise ValueError(f"sampled gait: cannot read {path}: {err}") from None
        if data.shape[1] != 2:
            raise ValueError(f"sampled gait: {path} must have exactly two columns (alpha1, alpha2)")
        return cls(samples=tuple(map(tuple, data)))

    def describe(self):
        return {"gait": self.name, "samples": np.asarray(self.samples).tolist()}


@dataclass(frozen=True)
class GaitKind:
    """One named gait of the configs and the CLI: how to build it, and what its parameters mean."""

    make: object  # (amplitude, direction) -> Gait
    directed: bool  # the direction (cw, ccw) changes the gait
    swept: bool  # the comparison draws RFT curves over its amplitude (the paper's Figs. 5A, 5B)
    amplitude: str  # what gait.amplitude means


#: THE registry of gait names (config's gait.name, the CLI's --gait, the comparison's sweep families)
GAITS = {
    "circle": GaitKind(make=lambda a, d: Circle(amplitude=a, direction=d), directed=True, swept=True,
                       amplitude="radius in shape space [rad]"),
    "figure8": GaitKind(make=lambda a, d: FigureEight(amplitude=a), directed=False, swept=True,
                        amplitude="lobe size a [rad]"),
    "butterfly": GaitKind(make=lambda a, d: butterfly(scale=a), directed=False, swept=False,
                          amplitude="scale factor of the published coefficients"),
}
GAIT_NAMES = tuple(GAITS)


def make_gait(name: str, amplitude: float = 1.0, direction: str = "ccw") -> Gait:
    """A gait of the registry ``GAITS``: circle (amplitude, direction), figure8 (amplitude), butterfly (amplitude
    scales it)."""
    if name not in GAITS:
        raise ValueError(f"unknown gait {name!r}; choose one of {', '.join(GAIT_NAMES)}")
    return GAITS[name].make(amplitude, direction)
