"""Mutable DEM state: particle arrays (host description and device arrays) and the bodies' pose/twist/wrench.

``ParticleArrays`` is the host-side (numpy) description of a set of spheres, validated on construction.
``State`` holds the same data on the Taichi device (f64 ndarrays) plus everything needed for a bitwise-exact
restart: the forces and torques of the last force evaluation (velocity Verlet's first kick uses them), the
positions at the last neighbour-list build (so a restarted run rebuilds the very same list and reorders at the
very same steps), the tangential history of the optional Mindlin law, the step counter and the time.

Memory order: the engine periodically reorders particles by grid cell for locality; ``particle_id`` is the
permanent identity.  ``State.to_numpy()`` returns arrays in memory order (``by_id=True`` sorts them by id).
Bodies: B oriented boxes with fixed ``body_half_extents`` (B, 3); their pose (position, rotation matrix) and
twist (linear and angular velocity, world frame) are set by the caller (``Engine.set_bodies``), their force
and torque about their own centre (world frame) are written by the engine (``Engine.body_wrenches``).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from dem import runtime

# Keys of State.to_numpy() that hold per-particle arrays (memory order).
PARTICLE_KEYS = ("position", "velocity", "angular_velocity", "radius", "mass", "particle_id", "force", "torque",
                 "position_at_build")
HISTORY_KEYS = ("pair_history", "wall_history", "body_history")
BODY_KEYS = ("body_half_extents", "body_position", "body_rotation", "body_velocity", "body_angular_velocity",
             "body_force", "body_torque")
SCALAR_KEYS = ("step", "time", "forces_valid", "build_valid")
_STATE_IDS = itertools.count()


def _as_array(name, value, shape, dtype=np.float64):
    arr = np.ascontiguousarray(np.asarray(value, dtype=dtype))
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        bad = int(np.argwhere(~np.isfinite(arr))[0][0])
        raise ValueError(f"{name} must be finite; entry {bad} is not")
    return arr


@dataclass
class ParticleArrays:
    """Host-side spheres: position (N,3) [m], velocity (N,3) [m/s], angular_velocity (N,3) [rad/s],
    radius (N,) [m] > 0, mass (N,) [kg] > 0, particle_id (N,) int32 (unique, permanent)."""

    position: np.ndarray
    radius: np.ndarray
    mass: np.ndarray
    velocity: np.ndarray | None = None
    angular_velocity: np.ndarray | None = None
    particle_id: np.ndarray | None = None

    def __post_init__(self):
        pos = np.asarray(self.position, dtype=np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or pos.shape[0] < 1:
            raise ValueError(f"ParticleArrays.position must have shape (N, 3) with N >= 1, got {pos.shape}")
        n = pos.shape[0]
        self.position = _as_array("ParticleArrays.position", pos, (n, 3))
        self.radius = _as_array("ParticleArrays.radius", np.broadcast_to(self.radius, (n,)), (n,))
        self.mass = _as_array("ParticleArrays.mass", np.broadcast_to(self.mass, (n,)), (n,))
        if np.any(self.radius <= 0):
            i = int(np.argmax(self.radius <= 0))
            raise ValueError(f"ParticleArrays.radius must be > 0 (got {self.radius[i]!r} for particle {i})")
        if np.any(self.mass <= 0):
            i = int(np.argmax(self.mass <= 0))
            raise ValueError(f"ParticleArrays.mass must be > 0 (got {self.mass[i]!r} for particle {i})")
        zeros = np.zeros((n, 3))
        self.velocity = _as_array("ParticleArrays.velocity", zeros if self.velocity is None else self.velocity, (n, 3))
        self.angular_velocity = _as_array("ParticleArrays.angular_velocity",
                                          zeros if self.angular_velocity is None else self.angular_velocity, (n, 3))
        ids = np.arange(n) if self.particle_id is None else self.particle_id
        self.particle_id = _as_array("ParticleArrays.particle_id", ids, (n,), np.int32)
        if np.any(self.particle_id < 0) or np.unique(self.particle_id).size != n:
            raise ValueError("ParticleArrays.particle_id must be unique non-negative integers")

    @classmethod
    def from_density(cls, position, radius, density, velocity=None, angular_velocity=None, particle_id=None):
        """Spheres of the given radius and density [kg/m^3] (mass = density 4/3 pi R^3)."""
        position = np.asarray(position, dtype=np.float64)
        n = position.shape[0] if position.ndim == 2 else 0
        density = np.broadcast_to(np.asarray(density, dtype=np.float64), (n,))
        if np.any(~np.isfinite(density)) or np.any(density <= 0):
            i = int(np.argmax(~(density > 0)))
            raise ValueError(f"density must be > 0 (got {density[i]!r} for particle {i})")
        radius = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,))
        if np.any(~(radius > 0)):
            i = int(np.argmax(~(radius > 0)))
            raise ValueError(f"ParticleArrays.radius must be > 0 (got {radius[i]!r} for particle {i})")
        mass = density * (4.0 / 3.0) * np.pi * radius**3
        return cls(position=position, radius=radius, mass=mass, velocity=velocity,
                   angular_velocity=angular_velocity, particle_id=particle_id)

    def __len__(self):
        return self.position.shape[0]


def _vec_ndarray(n):
    import taichi as ti
    return ti.Vector.ndarray(3, ti.f64, shape=max(int(n), 1))


def _scalar_ndarray(n, dtype):
    import taichi as ti
    return ti.ndarray(dtype, shape=max(int(n), 1))


class State:
    """Device arrays of one particle system (+ bodies).  Build with :meth:`from_particles` or :meth:`from_numpy`.

    Attributes (Taichi ndarrays, memory order): position, velocity, angular_velocity, force, torque,
    position_at_build (vec3 f64); radius, mass (f64); particle_id (i32).  force/torque are the totals of the
    last force evaluation (gravity and every contact; torque about the sphere centre).  Bodies: body_position,
    body_velocity, body_angular_velocity, body_force, body_torque (vec3), body_rotation (3x3).
    Host attributes: n_particles, n_bodies, body_half_extents (B,3), step, time, forces_valid, build_valid.
    """

    def __init__(self, n_particles: int, n_bodies: int = 0):
        import taichi as ti
        runtime.require()
        self.n_particles = int(n_particles)
        self.n_bodies = int(n_bodies)
        n, b = self.n_particles, self.n_bodies
        for name in ("position", "velocity", "angular_velocity", "force", "torque", "position_at_build"):
            setattr(self, name, _vec_ndarray(n))
        self.radius = _scalar_ndarray(n, ti.f64)
        self.mass = _scalar_ndarray(n, ti.f64)
        self.particle_id = _scalar_ndarray(n, ti.i32)
        for name in ("body_position", "body_velocity", "body_angular_velocity", "body_force", "body_torque"):
            setattr(self, name, _vec_ndarray(b))
        self.body_rotation = ti.Matrix.ndarray(3, 3, ti.f64, shape=max(b, 1))
        self.body_rotation.from_numpy(np.tile(np.eye(3), (max(b, 1), 1, 1)))
        self.body_half_extents = np.zeros((b, 3))
        self.step = 0
        self.time = 0.0
        self.forces_valid = False   # force/torque hold F(x(t), v) of the current positions
        self.build_valid = False    # position_at_build is the neighbour-list build of the current memory order
        self.history = None         # dict of ndarrays when a Mindlin law is used (allocated by the engine)
        self.version = 0            # bumped by load_numpy so an engine knows to rebuild its neighbour list
        self.uid = next(_STATE_IDS)  # never reused (unlike id()), so an engine cannot mistake a new state

    # ----------------------------------------------------------------------------------------------------
    @classmethod
    def from_particles(cls, particles: ParticleArrays, body_half_extents=None) -> "State":
        """A fresh state (step 0) from host particle arrays and optional body half extents (B, 3) [m]."""
        if not isinstance(particles, ParticleArrays):
            raise ValueError("particles must be a dem.state.ParticleArrays")
        half = np.zeros((0, 3)) if body_half_extents is None else np.asarray(body_half_extents, dtype=np.float64)
        half = half.reshape(-1, 3)
        if np.any(~(half > 0)):
            raise ValueError("body_half_extents must be > 0 (shape (B, 3), metres)")
        data = {"position": particles.position, "velocity": particles.velocity,
                "angular_velocity": particles.angular_velocity, "radius": particles.radius,
                "mass": particles.mass, "particle_id": particles.particle_id, "body_half_extents": half}
        return cls.from_numpy(data)

    @classmethod
    def from_numpy(cls, data: dict) -> "State":
        """A state from a dict as returned by :meth:`to_numpy` (missing optional keys default to zero)."""
        pos = np.asarray(data["position"])
        half = np.asarray(data.get("body_half_extents", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
        state = cls(pos.shape[0], half.shape[0])
        state.load_numpy(data)
        return state

    def load_numpy(self, data: dict) -> None:
        """Overwrite this state's arrays from a dict of :meth:`to_numpy` (same N and B)."""
        n, b = self.n_particles, self.n_bodies
        pos = _as_array("position", data["position"], (n, 3))
        radius = _as_array("radius", data["radius"], (n,))
        mass = _as_array("mass", data["mass"], (n,))
        if np.any(radius <= 0):
            raise ValueError("radius must be > 0")
        if np.any(mass <= 0):
            raise ValueError("mass must be > 0")
        ids = _as_array("particle_id", data.get("particle_id", np.arange(n)), (n,), np.int32)
        if np.unique(ids).size != n or np.any(ids < 0):
            raise ValueError("particle_id must be unique non-negative integers")
        zeros3 = np.zeros((n, 3))
        self._upload(self.position, pos)
        for name in ("velocity", "angular_velocity", "force", "torque", "position_at_build"):
            self._upload(getattr(self, name), _as_array(name, data.get(name, zeros3), (n, 3)))
        self._upload(self.radius, radius)
        self._upload(self.mass, mass)
        self._upload(self.particle_id, ids)
        half = np.asarray(data.get("body_half_extents", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
        if half.shape != (b, 3):
            raise ValueError(f"body_half_extents must have shape ({b}, 3), got {half.shape}")
        self.body_half_extents = half.copy()
        for name in ("body_position", "body_velocity", "body_angular_velocity", "body_force", "body_torque"):
            self._upload(getattr(self, name), _as_array(name, data.get(name, np.zeros((b, 3))), (b, 3)))
        rot = _as_array("body_rotation", data.get("body_rotation", np.tile(np.eye(3), (b, 1, 1))), (b, 3, 3))
        self._upload(self.body_rotation, rot)
        self.step = int(np.asarray(data.get("step", 0)))
        self.time = float(np.asarray(data.get("time", 0.0)))
        self.forces_valid = bool(np.asarray(data.get("forces_valid", False)))
        self.build_valid = bool(np.asarray(data.get("build_valid", False)))
        self.history = None
        if "pair_history" in data:
            self._history_numpy = {k: np.asarray(data[k]) for k in HISTORY_KEYS if k in data}
        else:
            self._history_numpy = None
        self.version += 1

    @staticmethod
    def _upload(nd, arr):
        if arr.shape[0] == 0:
            return
        nd.from_numpy(np.ascontiguousarray(arr))

    def to_numpy(self, by_id: bool = False) -> dict[str, np.ndarray]:
        """Everything needed for an exact restart, as numpy arrays (memory order unless ``by_id``).

        A dict sorted ``by_id`` is for output only: restarting from it is exact in the physics but not
        bitwise (the memory order, hence summation order, differs), and Mindlin history (aligned with the
        neighbour-list slots of the memory order) is not carried over."""
        n, b = self.n_particles, self.n_bodies
        out = {}
        for name in PARTICLE_KEYS:
            out[name] = getattr(self, name).to_numpy()[:n].copy()
        out["body_half_extents"] = self.body_half_extents.copy()
        for name in ("body_position", "body_velocity", "body_angular_velocity", "body_force", "body_torque",
                     "body_rotation"):
            out[name] = getattr(self, name).to_numpy()[:b].copy()
        if self.history is not None:
            for name, nd in self.history.items():
                out[name] = nd.to_numpy()[:n].copy()
        elif getattr(self, "_history_numpy", None) is not None:
            out.update({k: v.copy() for k, v in self._history_numpy.items()})
        out["step"] = np.array(self.step, dtype=np.int64)
        out["time"] = np.array(self.time, dtype=np.float64)
        out["forces_valid"] = np.array(self.forces_valid)
        out["build_valid"] = np.array(self.build_valid)
        if by_id:
            order = np.argsort(out["particle_id"], kind="stable")
            for name in PARTICLE_KEYS + HISTORY_KEYS:
                if name in out:
                    out[name] = out[name][order]
            out["build_valid"] = np.array(False)
        return out

    def particles(self) -> ParticleArrays:
        """Host copy of the particle arrays (memory order)."""
        d = self.to_numpy()
        return ParticleArrays(position=d["position"], radius=d["radius"], mass=d["mass"], velocity=d["velocity"],
                              angular_velocity=d["angular_velocity"], particle_id=d["particle_id"])
