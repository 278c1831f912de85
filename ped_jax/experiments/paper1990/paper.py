"""What Preissler & Schaeufele (AIAA 90-1276, 1990) report, and the targets of the reproduction.

The paper's numbers are given relative to the reference derivatives (classification): the
start and final offsets of Table 1, the coupled runaway of Fig. 3, the iteration counts and
the CPU claim. The targets say how close the reproduction must come; the tests check them,
the demo reports the measured figures beside the paper's.
"""

TITLE = ("Equation decoupling - a new approach to the aerodynamic identification of unstable "
         "aircraft (Preissler & Schaeufele, AIAA 90-1276, 1990)")
SAMPLES = 236
DT_S = 0.0125
ITERATIONS = 9  # "nine iterations were run with the parameter estimation program"
TIME_TO_DOUBLE_S = 0.2

START_OFFSETS_PCT = {
    "CN_alpha": 62.0, "CN_q": 73.0, "CN_eta_can": 47.0,
    "Cm_alpha": 72.0, "Cm_q": 57.0, "Cm_eta_can": 125.0,
}
"""Table 1: offsets [%] of the start values from the reference derivatives."""
FINAL_OFFSETS_PCT = {
    "CN_alpha": 0.7, "CN_q": 0.01, "CN_eta_can": 27.0,
    "Cm_alpha": 3.3, "Cm_q": 2.2, "Cm_eta_can": 8.7,
}
"""Table 1: offsets [%] of the final values (linear kinematic model, equations decoupled)."""
ITERATIONS_TO_FINAL = 3  # Fig. 6: "after three iterations every parameter is at its final value"
COUPLED_REFERENCE = {"time_s": 2.9, "q_deg_s": -8700.0}  # Fig. 3
CPU_DECOUPLED_OVER_COUPLED = 0.5  # "reduced to about 50 % as compared with the completely coupled case"

# -- targets of the reproduction ------------------------------------------------------------
FIT_TOLERANCE_PCT = 2.0
"""The data set's least-squares linear fit along the maneuver is within this of the trim
derivatives, for each estimated derivative (locally well described by derivatives)."""
CR_STD_FACTOR = 2.0
"""A final offset is reproduced when within the paper's figure or this many CR std."""
STAY_WITHIN_PCT = 0.1
"""Convergence: every estimate within this of its final value ..."""
ITERATIONS_TO_FINAL_MAX = 4
"""... from this iteration on."""
KINEMATICS_AGREEMENT_CR_STD = 1.0
"""Linear and nonlinear kinematic models agree within this many CR std."""
NO_MODEL_ERROR_PCT = 0.01
NO_MODEL_ERROR_ITERATIONS = 3
"""Data without model error: every offset below NO_MODEL_ERROR_PCT after this many iterations."""
DEMO_WALL_S = 60.0
"""``python -m ped_jax demo`` on the development machine (2 cores)."""


def start_values(reference, offsets_pct=START_OFFSETS_PCT) -> dict[str, float]:
    """Start values ``reference * (1 + offset/100)`` of the estimated derivatives."""
    return {n: float(reference[n]) * (1.0 + float(o) / 100.0) for n, o in offsets_pct.items()}


def offsets_pct(values, reference, names) -> dict[str, float]:
    """Relative offsets [%] of ``values`` from ``reference``."""
    return {n: 100.0 * (float(values[n]) / float(reference[n]) - 1.0) for n in names}
