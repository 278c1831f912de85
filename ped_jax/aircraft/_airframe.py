"""Mass, inertia and geometry of a representative EF2000-class canard delta, and the flight point.

Sources (public, scaled; no classified or manufacturer data):

* Geometry: published Eurofighter Typhoon figures, span 10.95 m, length 15.96 m,
  gross wing area 51.2 m^2 (50 m^2 used as reference area), foreplane area 2.4 m^2.
  Mean aerodynamic chord of a cropped delta with taper ~0.15:
  c_r = 2 S / (b (1 + lambda)) = 7.9 m, cbar = 2/3 c_r (1 + lambda + lambda^2) / (1 + lambda) = 5.4 m.
* Mass: 16 000 kg, about basic empty mass (~11 t) + 60 % internal fuel (~5 t full),
  pilot, gun ammunition and four air-to-air missiles.
* Inertia: F-16 values of Stevens, Lewis & Johnson, "Aircraft Control and Simulation"
  (Ixx 12 875, Iyy 75 674, Izz 85 552, Ixz 1 331 kg m^2 at 9 299 kg), scaled with
  mass * length^2 (pitch), mass * span^2 (roll), and their mean (yaw).
"""

import equinox as eqx

from ._atmosphere import G0


class Airframe(eqx.Module):
    """Rigid-body constants (SI units, body axes x forward, y right, z down)."""

    mass: float = 16000.0  # kg
    Ix: float = 30000.0  # kg m^2
    Iy: float = 147000.0  # kg m^2
    Iz: float = 181000.0  # kg m^2
    Ixz: float = 2800.0  # kg m^2
    S: float = 50.0  # m^2, reference wing area
    cbar: float = 5.4  # m, mean aerodynamic chord
    b: float = 10.95  # m, span
    g: float = G0  # m/s^2


class FlightPoint(eqx.Module):
    """Trim condition: straight, wings-level, horizontal flight at altitude and Mach."""

    altitude: float = 5000.0  # m (ISA)
    mach: float = 0.55


__all__ = ["Airframe", "FlightPoint"]
