"""Sensorless homing of a tendon-sheath instrument (Yi, Home position tuning for endoscopic
surgical robots, NTU FYP report 2024) as a block diagram.

The test bed (Yi 2.2.1, 3.3, 4.1): an MX-106 in current-based position mode drives a distal pulley through
a 1 m tendon-sheath; the pulley's tip meets a wall at home +/- the contact angle. Homing (Yi 4.2)
sweeps toward each wall until the motor current rises, and takes the midpoint of the two contacts
(4.2.5). Here the simulated bench (a periodic plant at the 5 ms sample period) and the homing state
machine (event-driven: one command per sample) are wired by port name, with a recorder logging the
samples. The machine runs the "improved" method (hinge fit of the contact onset, lag correction
from the free-sliding current, which addresses the report's limitation in 5.2.5).

Part 2 analyses the same recorded log with `analyse_log`, which does not know the procedure that
recorded it, and prints the home with its uncertainty (expanded, k = 3).

Run: python examples/sensorless_homing.py
"""

import math

import numpy as np

from trocar.calibration import HomingConfig, HomingStateMachine
from trocar.calibration.homing import analyse_log
from trocar.sim.homing.bench import (
    REPORT_CONTACT_CURRENT_A,
    TendonBench,
    TendonBenchSystem,
    setup_config,
)
from trocar.system import DiagramBuilder, Recorder, SimulatedClock

SHEATH = "sine"  # the y = sin(x) sheath, the most curved: accumulated bend 180 deg (Yi 3.3, Fig. 3.6)
CONTACT_DEG = 53.3  # the middle contact angle of Yi 3.3, Fig. 3.7
START_DEG = -20.0  # start 20 deg off the true home
SEED = 1

# ----------------------------------------------------------------------------- the bench and the diagram
config = HomingConfig(method="improved", contact_current_a=REPORT_CONTACT_CURRENT_A[SHEATH])  # Goal Current cap (Yi 4.2.3)
bench = TendonBench.at_start(setup_config(SHEATH, CONTACT_DEG, np.random.default_rng(SEED)), START_DEG)
bench.goal_current_a = config.contact_current_a
rate_hz = 1.0 / config.sample_period_s

b = DiagramBuilder()
b.add("bench", TendonBenchSystem(bench, np.random.default_rng(SEED + 100), rate_hz=rate_hz))  # servo + tendon + walls
b.add("machine", HomingStateMachine(config))  # samples in, servo commands out
b.add("log", Recorder({"position_rad": float, "current_a": float}))  # one row per sample
b.connect("bench", "machine")  # time_s, position_rad, current_a
b.connect("machine", "bench.command")  # goal position, profile velocity, torque
b.connect("bench", "log")
diagram = b.build()
machine = diagram.system("machine")

# run for at most 120 simulated seconds, until the machine has finished (its command says done)
t = SimulatedClock(diagram, rate_hz).run(120.0, until=lambda t, d: d.output("machine").done)
# On the MX-106 the same machine runs in trocar.hardware.homing_run.build_homing_diagram, between the
# servo's read and write blocks (ServoReader, ServoWriter over DriverServo), paced to the wall clock.

true_home_deg = math.degrees(diagram.system("bench").bench.true_home_rad)
print(f"Part 1: homing state machine ({config.method}), sheath {SHEATH}, contact angle {CONTACT_DEG} deg, start {START_DEG:+.1f} deg")
print(f"  state {machine.state} after {t:.2f} s simulated")
if machine.state != "done":
    raise SystemExit(f"homing failed: {machine.error_}")
res = machine.result_
home_deg = math.degrees(res.home_rad)
print(f"  contacts found: {len(res.contacts)}")
print(f"  home found {home_deg:.3f} deg, true home {true_home_deg:.3f} deg, error {home_deg - true_home_deg:+.3f} deg")

# ----------------------------------------------------------------------------- the same log, procedure-independent
log = diagram.system("log").arrays()
samples = np.column_stack([log["t_s"], np.degrees(log["position_rad"]), log["current_a"]])
fit = analyse_log(samples, units="si")
print(f"\nPart 2: analyse_log on the recorded log ({len(samples)} samples, {len(fit.contacts)} contacts)")
print(f"  walls {fit.walls_deg[0]:.3f} / {fit.walls_deg[1]:.3f} deg, lag correction: {fit.lag_deg is not None}")
print(f"  home {fit.home_deg:.3f} deg +/- {fit.home_uncertainty_deg:.3f} deg (k = {fit.coverage_factor:g}; sd {fit.home_sd_deg:.3f}, noise bound {fit.home_sd_noise_deg:.3f})")
print(f"  error {fit.home_deg - true_home_deg:+.3f} deg, within the uncertainty: {abs(fit.home_deg - true_home_deg) <= fit.home_uncertainty_deg}")
print(f"  identified to 0.3 deg: {fit.identified}" + ("" if fit.identified else f" ({fit.identified_note})"))
