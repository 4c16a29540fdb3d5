"""Every constant of the drone model (docs/architecture.md, Simulator) in one frozen dataclass."""

from __future__ import annotations

from dataclasses import dataclass

from fly360.errors import Fly360Error

YAW_MODES = ("fixed", "track")


@dataclass(frozen=True)
class SimConfig:
    """Simulator constants. ``randomize=False`` makes the model deterministic and nominal.

    With ``randomize=False`` the per-environment parameters take their nominal values (``k_thr_mean``,
    ``drag_nominal``, no wind, no thrust error), the OU disturbance is off and every step lasts ``dt_mean``.
    """

    gravity: float = 9.80665  # m/s^2
    dt_mean: float = 1.0 / 15.0  # s
    dt_std: float = 0.1 / 15.0  # s, per-step jitter
    dt_min: float = 0.2 / 15.0  # s, jittered steps are clipped here (kept positive)
    k: float = 1.0  # 1/s, a_cmd = k (u - v_hat)
    k_thr_mean: float = 12.0  # 1/s, thrust first-order rate
    k_thr_std: float = 1.2
    k_thr_min: float = 1.0  # clip of the sampled rate
    drag_range: tuple[float, float] = (0.3, 0.45)  # 1/s, linear drag on (v - wind)
    drag_nominal: float = 0.375  # used when randomize is False
    wind_std: tuple[float, float, float] = (1.0, 1.0, 0.2)  # m/s, per episode
    thrust_error_std: float = 0.01  # factor 1 + N(0, std)
    ou_theta: float = 0.5  # 1/s, mean reversion of the acceleration disturbance
    ou_sigma: float = 0.2  # m/s^2, its stationary standard deviation
    grad_decay: float = 0.4  # gradient through p and v scaled by grad_decay ** dt each step
    yaw_mode: str = "fixed"  # "fixed": yaw held per env; "track": first-order lag toward the command
    yaw_rate: float = 4.0  # 1/s, rate of the first-order yaw lag in "track" mode
    randomize: bool = True

    def __post_init__(self) -> None:
        if self.yaw_mode not in YAW_MODES:
            raise Fly360Error(f"SimConfig.yaw_mode must be one of {YAW_MODES}, got {self.yaw_mode!r}")
        if not self.dt_mean > 0 or not self.dt_min > 0:
            raise Fly360Error(f"SimConfig.dt_mean and dt_min must be positive, got {self.dt_mean}, {self.dt_min}")
        if not 0.0 < self.grad_decay <= 1.0:
            raise Fly360Error(f"SimConfig.grad_decay must be in (0, 1], got {self.grad_decay}")
        lo, hi = self.drag_range
        if not 0.0 <= lo <= hi:
            raise Fly360Error(f"SimConfig.drag_range must be 0 <= low <= high, got {self.drag_range}")
        if min(self.dt_std, self.k_thr_std, self.thrust_error_std, self.ou_sigma, *self.wind_std) < 0:
            raise Fly360Error("SimConfig standard deviations must be non-negative")
        if self.k_thr_mean <= 0 or self.k <= 0 or self.yaw_rate <= 0 or self.ou_theta <= 0:
            raise Fly360Error("SimConfig rates (k, k_thr_mean, yaw_rate, ou_theta) must be positive")
