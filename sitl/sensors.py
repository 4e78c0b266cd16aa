"""What the autopilot reports: EKF-like estimates and raw IMU values with configurable noise.

Each estimator update draws one noise sample for every quantity, and every stream sent between
two updates carries the same estimate (as PX4's uORB topics do). White Gaussian noise:
position (RTK, ~cm), velocity, Euler angles (sigma ~1e-3 rad), gyro, accelerometer, airspeed,
barometer. Geodetic position from NED by the local tangent plane about home (WGS-84 radii).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offline_synth.dynamics import R_ned_from_body

WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class SensorNoise:
    """1-sigma white noise of each reported quantity."""

    position_m: float = 0.02
    velocity_mps: float = 0.02
    attitude_rad: float = 1e-3
    gyro_radps: float = 0.003
    accel_mps2: float = 0.05
    airspeed_mps: float = 0.2
    baro_alt_m: float = 0.1

    @classmethod
    def zero(cls) -> SensorNoise:
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Home:
    """Home / EKF origin: geodetic position of the ground station (deg, deg, m AMSL)."""

    lat_deg: float = 36.1627
    lon_deg: float = -96.8362
    alt_amsl_m: float = 300.0


def ned_to_geodetic(n_m: float, e_m: float, d_m: float, home: Home) -> tuple[float, float, float]:
    """Local tangent plane -> (lat deg, lon deg, alt m AMSL), first order in n/R."""
    lat0 = math.radians(home.lat_deg)
    s = math.sin(lat0)
    rn = WGS84_A_M / math.sqrt(1.0 - WGS84_E2 * s * s)  # prime vertical radius
    rm = rn * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s * s)  # meridian radius
    lat = home.lat_deg + math.degrees(n_m / rm)
    lon = home.lon_deg + math.degrees(e_m / (rn * math.cos(lat0)))
    return lat, lon, home.alt_amsl_m - d_m


def euler_to_quaternion(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """3-2-1 Euler angles -> (w, x, y, z) quaternion of R_IB (Eq. (5)), MAVLink order."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def isa_pressure_hpa(alt_amsl_m: float) -> float:
    """ISA troposphere static pressure (hPa)."""
    return 1013.25 * (1.0 - 2.25577e-5 * alt_amsl_m) ** 5.25588


@dataclass(frozen=True)
class Estimate:
    """One EKF-like output sample (units and frames in the names)."""

    time_boot_us: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    euler_rad: tuple[float, float, float]  # roll, pitch, yaw
    quaternion_wxyz: tuple[float, float, float, float]
    rates_body_radps: tuple[float, float, float]  # estimator's (bias-corrected) body rates
    gyro_body_radps: tuple[float, float, float]  # raw gyro
    accel_body_mps2: tuple[float, float, float]  # specific force
    mag_body_gauss: tuple[float, float, float]
    airspeed_mps: float
    groundspeed_mps: float
    abs_pressure_hpa: float
    diff_pressure_hpa: float
    pressure_alt_m: float


class Sensors:
    """Turns truth into `Estimate`s; `rng` is the only randomness."""

    #: Earth field (NED, gauss) rotated into body for the magnetometer.
    MAG_NED_GAUSS = (0.23, 0.02, 0.45)

    def __init__(self, noise: SensorNoise, home: Home, rng: np.random.Generator) -> None:
        self.noise, self.home, self.rng = noise, home, rng

    def _n(self, sigma: float, k: int) -> np.ndarray:
        if sigma <= 0.0:
            return np.zeros(k)
        return sigma * self.rng.standard_normal(k)

    def measure(
        self,
        time_boot_us: int,
        x: list[float],
        vel_ned_mps: tuple[float, float, float],
        specific_force_body: tuple[float, float, float],
        airspeed_mps: float,
        rho: float,
    ) -> Estimate:
        nz = self.noise
        pos = np.array(x[0:3]) + self._n(nz.position_m, 3)
        vel = np.array(vel_ned_mps) + self._n(nz.velocity_mps, 3)
        eul = np.array(x[3:6]) + self._n(nz.attitude_rad, 3)
        eul[2] = math.atan2(math.sin(eul[2]), math.cos(eul[2]))
        gyro = np.array(x[9:12]) + self._n(nz.gyro_radps, 3)
        acc = np.array(specific_force_body) + self._n(nz.accel_mps2, 3)
        lat, lon, alt = ned_to_geodetic(float(pos[0]), float(pos[1]), float(pos[2]), self.home)
        q = euler_to_quaternion(float(eul[0]), float(eul[1]), float(eul[2]))
        # magnetometer: R_BI m_ned (true attitude)
        R = R_ned_from_body(x[3], x[4], x[5])
        mag = R.T @ np.array(self.MAG_NED_GAUSS)
        true_alt = self.home.alt_amsl_m - x[2]
        baro_alt = true_alt + float(self._n(nz.baro_alt_m, 1)[0])
        aspd = max(airspeed_mps + float(self._n(nz.airspeed_mps, 1)[0]), 0.0)
        return Estimate(
            time_boot_us=time_boot_us,
            pos_ned_m=(float(pos[0]), float(pos[1]), float(pos[2])),
            vel_ned_mps=(float(vel[0]), float(vel[1]), float(vel[2])),
            lat_deg=lat,
            lon_deg=lon,
            alt_amsl_m=alt,
            euler_rad=(float(eul[0]), float(eul[1]), float(eul[2])),
            quaternion_wxyz=q,
            rates_body_radps=(float(gyro[0]), float(gyro[1]), float(gyro[2])),
            gyro_body_radps=(float(gyro[0]), float(gyro[1]), float(gyro[2])),
            accel_body_mps2=(float(acc[0]), float(acc[1]), float(acc[2])),
            mag_body_gauss=(float(mag[0]), float(mag[1]), float(mag[2])),
            airspeed_mps=aspd,
            groundspeed_mps=math.hypot(float(vel[0]), float(vel[1])),
            abs_pressure_hpa=isa_pressure_hpa(baro_alt),
            diff_pressure_hpa=0.5 * rho * aspd * aspd / 100.0,
            pressure_alt_m=baro_alt,
        )
