"""A Gymnasium environment over the station model, for training controllers on the optimization set only.

:class:`StationEnv` steps the paper's dynamics with the arithmetic of :func:`ems_core.policies.run_day`,
so that a policy played in it gets the costs the assessment gives it; :class:`FlatStationEnv` is the
same environment with one Box for the observation and one for the action. docs/own-controller.md.
"""

from __future__ import annotations

from typing import NamedTuple

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ems_core import dynamics
from ems_core.policies import locked_mode, next_mode_state
from ems_core.scenarios import ScenarioSet, require_optimization
from ems_core.station import Station

#: the observation's ``prev_mode`` at t = 0, before any mode was set
NO_MODE = 2


class StationEnv(gym.Env):
    """One day of the station a episode: T steps of the protocol's observation, action and stage criterion.

    Parameters
    ----------
    station : Station
        Its λ prices the PM10 in the reward (a tuned station: :func:`make_env`).
    scenarios : ScenarioSet
        The optimization set; the sealed assessment set is refused (``SealedSetError``).

    Notes
    -----
    A battery power outside the range the SoC allows is clipped into it and a mode the minimum dwell
    forbids is replaced by the imposed one; ``info`` says so (``clipped``, ``mode_imposed``).
    """

    metadata = {"render_modes": []}

    def __init__(self, station: Station, scenarios: ScenarioSet):
        self.scenarios = require_optimization(scenarios)
        if scenarios.n_steps != station.n_steps:
            raise ValueError(f"scenarios of {scenarios.n_steps} steps for a station of {station.n_steps}")
        self.station = station
        self._stage = dynamics.stage_data(station)
        A, B = dynamics.pm10_coefficients(station)
        self._A, self._B = A.tolist(), B.tolist()
        inp = station.inputs
        self._demand = inp.demand_kw[1:].tolist()
        self._price = inp.price_eur_per_kwh[1:].tolist()
        self._powers = [float(p) for p in station.ventilation.powers_kw]
        b = station.battery
        T, big = station.n_steps, np.finfo(np.float64).max
        tol = dynamics.SOC_ROUNDING_TOL_KWH  # a SoC may pass its bound by rounding
        self.observation_space = spaces.Dict({
            "t": spaces.Discrete(T + 1),  # T after the day's last step
            "soc_kwh": spaces.Box(b.soc_min_kwh - tol, b.soc_max_kwh + tol, (1,), np.float64),
            "pm10_ugm3": spaces.Box(0.0, big, (1,), np.float64),
            "last_braking_kwh": spaces.Box(0.0, big, (1,), np.float64),
            "prev_mode": spaces.Discrete(3),  # 0 low, 1 high, NO_MODE at t = 0
            "steps_in_mode": spaces.Discrete(T + station.ventilation.min_dwell_steps + 1),
        })
        self.action_space = spaces.Dict({
            "battery_kw": spaces.Box(b.power_min_kw, b.power_max_kw, (1,), np.float64),
            "mode": spaces.Discrete(2),
        })
        self.day = -1
        self._w: list[float] = []
        self._t = 0

    def reset(self, *, seed=None, options=None):
        """Start a day drawn from the optimization set (``options={"day": i}`` picks day i)."""
        super().reset(seed=seed)
        day = (options or {}).get("day")
        n = self.scenarios.n
        if day is None:
            day = int(self.np_random.integers(n))
        elif isinstance(day, bool) or not isinstance(day, (int, np.integer)) or not 0 <= day < n:
            raise ValueError(f"day must be a whole number in [0, {n}), got {day!r}")
        self.day = int(day)
        self._w = self.scenarios.braking_kwh[self.day].tolist()
        b = self.station.battery
        self._t, self._s, self._c = 0, float(b.initial_soc_kwh), float(self.station.air.initial_pm10_ugm3)
        self._prev, self._held = None, 0
        return self._obs(), {"day": self.day}

    def _obs(self) -> dict:
        return {"t": self._t, "soc_kwh": np.array([self._s]), "pm10_ugm3": np.array([self._c]),
                "last_braking_kwh": np.array([self._w[self._t]]),
                "prev_mode": NO_MODE if self._prev is None else self._prev,
                "steps_in_mode": self._held}

    def step(self, action):
        """Apply one step's controls; the reward is minus the stage criterion (money + λ c_{t+1} + charges, €)."""
        if not self._w or self._t >= self.station.n_steps:
            raise RuntimeError("call reset() before step(), and again after the day's last step")
        u, m, clipped, imposed = self._feasible(action)
        t, st = self._t, self.station
        dt = st.dt_h
        er = dt * (self._demand[t] + self._powers[m] + u) - self._w[t + 1]  # the simulator's node balance
        money = self._price[t] * max(er, 0.0)
        b = st.battery
        self._s += dynamics.soc_change_kwh(u, dt, b.charge_efficiency, b.discharge_efficiency)
        self._c = self._A[t][m] * self._c + self._B[t][m]
        stage = money + self._stage.pm10_price * self._c
        if st.operating_costs:  # as the simulator adds them: switching, then wear
            switched = self._prev is not None and m != self._prev
            stage = stage + st.ventilation.switch_cost_eur * switched + b.wear_cost_eur_per_kwh * (abs(u) * dt)
        self._prev, self._held = next_mode_state(st.ventilation.min_dwell_steps, self._prev, self._held, m)
        self._t += 1
        done = self._t == st.n_steps
        obs = self._obs()
        info = {"money_eur": money, "stage_eur": stage, "battery_kw": u, "mode": m, "clipped": clipped,
                "mode_imposed": imposed}
        return obs, -stage, done, False, info

    def _feasible(self, action) -> tuple[float, int, bool, bool]:
        """The action's (battery kW, mode), clipped into the feasible range and the dwell."""
        u = float(np.asarray(action["battery_kw"], dtype=float).reshape(-1)[0])
        m = int(action["mode"])
        if not np.isfinite(u) or m not in (0, 1):
            raise ValueError(f"battery_kw must be finite and mode 0 or 1, got {u!r} and {m!r}")
        lo, hi = dynamics.feasible_power_range(self.station, self._s)
        uc = min(max(u, lo), hi)
        lock = locked_mode(self.station.ventilation.min_dwell_steps, self._prev, self._held)
        mc = m if lock is None else lock
        return uc, mc, uc != u, mc != m


class FlatStationEnv(gym.Env):
    """:class:`StationEnv` with one Box each way, for libraries that want them (its ``env`` is the Dict form).

    The observation is (t, SoC kWh, PM10 µg/m³, last braking kWh, previous mode (−1 at t = 0), steps in
    mode); the action is in [−1, 1]²: the battery power as a share of its bound (−1 the largest discharge,
    1 the largest charge) and a mode score, high airflow when positive.
    """

    metadata = {"render_modes": []}

    def __init__(self, station: Station, scenarios: ScenarioSet):
        self.env = env = StationEnv(station, scenarios)
        b, big = env.station.battery, np.finfo(np.float64).max
        T, tol = env.station.n_steps, dynamics.SOC_ROUNDING_TOL_KWH
        self.observation_space = spaces.Box(
            np.array([0.0, b.soc_min_kwh - tol, 0.0, 0.0, -1.0, 0.0]),
            np.array([T, b.soc_max_kwh + tol, big, big, 1.0, T + env.station.ventilation.min_dwell_steps]),
            dtype=np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float64)
        self._power_kw = (-b.power_min_kw, b.power_max_kw)

    @staticmethod
    def flat(obs: dict) -> np.ndarray:
        """The flat observation of a :class:`StationEnv` observation."""
        prev = -1.0 if obs["prev_mode"] == NO_MODE else float(obs["prev_mode"])
        return np.array([obs["t"], obs["soc_kwh"][0], obs["pm10_ugm3"][0], obs["last_braking_kwh"][0], prev,
                         obs["steps_in_mode"]], dtype=np.float64)

    def reset(self, *, seed=None, options=None):
        """As :meth:`StationEnv.reset`, the observation flat."""
        super().reset(seed=seed)
        obs, info = self.env.reset(seed=seed, options=options)
        return self.flat(obs), info

    def step(self, action):
        """As :meth:`StationEnv.step`, from a flat action."""
        a = np.clip(np.asarray(action, dtype=float).reshape(-1), -1.0, 1.0)
        u = float(a[0]) * self._power_kw[bool(a[0] > 0)]
        obs, r, term, trunc, info = self.env.step({"battery_kw": np.array([u]), "mode": int(a[1] > 0.0)})
        return self.flat(obs), r, term, trunc, info


def make_env(profile="quick", station: Station | None = None, *, flat: bool = False) -> StationEnv | FlatStationEnv:
    """The environment of a profile: its tuned station (λ) and its optimization set."""
    from ems_core.scenarios import load_or_make_sets
    from ems_core.tuning import tuned_station

    station, _ = tuned_station(profile, station)
    from ems_core.profiles import get_profile

    opt, _ = load_or_make_sets(station, get_profile(profile) if isinstance(profile, str) else profile)
    return FlatStationEnv(station, opt) if flat else StationEnv(station, opt)


class Episode(NamedTuple):
    """One played day: per step its stage cost (€), controls, and whether the env clipped or imposed them."""

    stage_eur: np.ndarray  # (T,) minus the rewards
    battery_kw: np.ndarray  # (T,) as applied
    mode: np.ndarray  # (T,) as applied
    changed: np.ndarray  # (T,) bool: the env clipped the power or imposed the mode


def play_episode(env: StationEnv, policy, day: int) -> Episode:
    """Play one day of ``env`` with a protocol object (docs/own-controller.md), as run_day would tell it."""
    obs, _ = env.reset(options={"day": day})
    start = getattr(policy, "start_day", None)
    if callable(start):
        start(None)
    observe = getattr(policy, "observe_mode", None)
    T = env.station.n_steps
    stage, ub, mode, changed = np.empty(T), np.empty(T), np.empty(T, dtype=np.int64), np.empty(T, dtype=bool)
    for t in range(T):
        if callable(observe):
            observe(None if obs["prev_mode"] == NO_MODE else int(obs["prev_mode"]), int(obs["steps_in_mode"]))
        u, m = policy.decide(t, float(obs["soc_kwh"][0]), float(obs["pm10_ugm3"][0]), float(obs["last_braking_kwh"][0]))
        obs, r, _, _, info = env.step({"battery_kw": np.array([u]), "mode": int(m)})
        stage[t], ub[t], mode[t] = -r, info["battery_kw"], info["mode"]
        changed[t] = info["clipped"] or info["mode_imposed"]
    return Episode(stage, ub, mode, changed)
