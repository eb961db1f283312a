"""A tiny numpy stand-in for the DEM engine, for testing the run loop and writers without Taichi.

Ballistic particles under gravity with a floor spring, reordered in memory every 7 steps (as the
real engine reorders for locality), with the engine API the run loop uses (its health is checked by the real ``dem.diagnostics.health``).
"""

import dataclasses

import numpy as np

from dem.model import Container


@dataclasses.dataclass(frozen=True)
class FakeModel:
    dt: float = 1e-3
    gravity: tuple = (0.0, 0.0, -9.81)
    # dem.diagnostics.health checks positions against the container: a box far larger than the particles' range
    container: Container = Container((-1e3, -1e3, -1e3), (1e3, 1e3, 1e3), open_top=False)


class FakeState:
    def __init__(self, n, seed=0):
        rng = np.random.default_rng(seed)
        self.position = rng.uniform(0.0, 1.0, (n, 3))
        self.velocity = rng.normal(0.0, 0.1, (n, 3))
        self.angular_velocity = np.zeros((n, 3))
        self.radius = np.full(n, 0.01)
        self.particle_id = np.arange(n, dtype=np.int64)
        self.step_count = np.int64(0)

    @property
    def n_particles(self):
        return len(self.radius)

    def to_numpy(self):
        return {"position": self.position.copy(), "velocity": self.velocity.copy(),
                "angular_velocity": self.angular_velocity.copy(), "radius": self.radius.copy(),
                "particle_id": self.particle_id.copy(), "step_count": np.int64(self.step_count)}

    def load_numpy(self, arrays):
        self.position = np.array(arrays["position"])
        self.velocity = np.array(arrays["velocity"])
        self.angular_velocity = np.array(arrays["angular_velocity"])
        self.radius = np.array(arrays["radius"])
        self.particle_id = np.array(arrays["particle_id"])
        self.step_count = np.int64(arrays["step_count"])


class FakeEngine:
    def __init__(self, model=FakeModel(), blow_up_at=None):
        self.model = model
        self.dt = model.dt
        self.blow_up_at = blow_up_at
        self.steps_called = []

    def fixed_point_fault(self):
        return None                            # the fake sums in floating point, as Engine does by default

    def step(self, state, n_steps=1):
        self.steps_called.append(n_steps)
        g = np.asarray(self.model.gravity)
        for _ in range(n_steps):
            force = np.where(state.position[:, 2:3] < 0.0, -1e3 * state.position[:, 2:3], 0.0) * [0, 0, 1]
            state.velocity = state.velocity + self.dt * (g + force)
            state.position = state.position + self.dt * state.velocity
            state.step_count += 1
            if state.step_count % 7 == 0:  # memory reorder
                order = np.lexsort((state.particle_id, np.floor(state.position[:, 0] * 4)))
                for name in ("position", "velocity", "angular_velocity", "radius", "particle_id"):
                    setattr(state, name, getattr(state, name)[order])
            if self.blow_up_at is not None and state.step_count == self.blow_up_at:
                state.position[3, 1] = np.nan
