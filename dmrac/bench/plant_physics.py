"""Benchmark of the vehicle model alone (no MAVLink): physics steps and real-time factor.

- ``plant_physics_steps_per_s``: RK4 physics steps per wall-clock second of the vehicle
  alone (the compiled ``physics_step``: wind, RK4, ground, in one compiled loop), motor
  commands held at hover.
- ``plant_sim_rtf_no_mavlink``: simulated seconds per wall second of ``Simulator.step()``
  one step per call, with the PX4-style loops holding position in moderate turbulence.
- ``plant_sim_steps_per_s``: the same as steps per second.
"""

from __future__ import annotations

import time

import numpy as np
from numba import njit

from dmrac.plant_sitl.model import ModelConfig, PositionTarget, Simulator
from dmrac.plant_sitl.model.dynamics import N_STATE, physics_step

#: the figures run() reports (the docstring above defines each)
FIGURES = ("plant_physics_steps_per_s", "plant_sim_steps_per_s", "plant_sim_rtf_no_mavlink")
_WINDY = {"wind": {"mean_speed_m_s": 5.0, "turbulence": 2.0, "gust_amplitude_m_s": 2.0}}


@njit(cache=True)
def _physics_loop(n, dt, x, w_cmd, phys_a, env_a, noise, work, f_body):
    for k in range(n):
        physics_step(x, w_cmd, phys_a[0], env_a[0], dt, noise[k], work, f_body)


def _physics_only(sim: Simulator, n: int) -> float:
    """Wall seconds for ``n`` bare physics steps of ``sim``'s vehicle."""
    x = sim._x.copy()
    w_cmd = np.full(4, sim.hover_rotor_speed_rad_s)
    phys, env = sim._phys.copy(), sim._env.copy()
    work, f_body = np.zeros((6, N_STATE)), np.zeros(3)
    noise = np.random.default_rng(0).standard_normal((n, 3))
    args = (x, w_cmd, phys, env, noise, work, f_body)
    _physics_loop(1, sim.physics_dt_s, *args)  # compile outside the timing
    start = time.perf_counter()
    _physics_loop(n, sim.physics_dt_s, *args)
    return time.perf_counter() - start


def run(quick: bool = False) -> dict[str, float]:
    n = 40_000 if quick else 400_000
    sim = Simulator(ModelConfig.from_dict(_WINDY), seed=0)
    sim.place_hovering([0.0, 0.0, -10.0])
    physics_wall_s = _physics_only(sim, n)

    sim.set_target(PositionTarget(position_ned_m=np.array([0.0, 0.0, -10.0])))
    sim.step()  # compile outside the timing
    step = sim.step
    start = time.perf_counter()
    for _ in range(n):
        step()
    loop_wall_s = time.perf_counter() - start
    return {
        "plant_physics_steps_per_s": n / physics_wall_s,
        "plant_sim_steps_per_s": n / loop_wall_s,
        "plant_sim_rtf_no_mavlink": n * sim.physics_dt_s / loop_wall_s,
    }
