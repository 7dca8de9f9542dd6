"""The 5-DOF haptic interface for laparoscopic simulation (Mechanical design of a 5-DOF robotic
interface for haptic simulation of large-organ laparoscopic surgery): kinematics, isotropy, torques.

1. Forward kinematics (eqs. (1)-(8)) and inverse kinematics (eq. (9), with the sign of q2 corrected:
   q2 = atan2(x_p, z_p)) over random poses of the Table 1 workspace: inverse(forward(q)) == q.
   The tip Jacobian is checked against central differences of the forward kinematics.
2. Condition number of the rotational 3x3 block of the Jacobian (eq. (15), (17); Fig. 7) over the
   pitch/yaw square, its maximum and where it sits; a second algorithm (SVD of the Jacobian) and
   the closed form along q1 = 0, kappa = (1 + |sin q2|) / cos q2, check it.
3. Torque sizing by J^T (eq. (19)): the joint torques holding the 1 kg hanging weight of the tracking
   tests (Sec. 3) at the tip at full insertion (gravity along base +z, the tool hanging tip down),
   and the Table 1 handle moments plus 5 % (Sec. 2.3), which bound it: the 5 % is the robot's own weight.
4. The tracking test (Sec. 2.4) as a block diagram: desired joints -> joint PIDs on the encoders ->
   joint drives (backlash, friction, 1 kg payload) -> 20 Hz optical tracker, with recorders; one
   short lap, the tracker's tip against the desired circle.

Run: python examples/haptic_interface.py
"""

import numpy as np

from trocar.devices.haptic import (
    TABLE1_WORKSPACE,
    DesiredWorkspace,
    HapticInterface,
    condition_number_map,
    joint_torques_from_wrench,
    required_torques,
)

dev = HapticInterface()  # Table 2 link lengths, r = 6.5 mm (assumption, see docs/haptic.md)
rng = np.random.default_rng(0)

# ----------------------------------------------------------------------------- 1. kinematics
n = 1000
lo, hi = dev.insertion_range_m
q = np.column_stack([rng.uniform(-np.pi / 3, np.pi / 3, n), rng.uniform(-np.pi / 3, np.pi / 3, n),  # Table 1 pitch, yaw
                     rng.uniform(-np.radians(140), np.radians(140), n), rng.uniform(lo, hi, n) / dev.transmission_ratio])
R, p_tip_base = dev.forward(q)
q_back = dev.inverse(p_tip_base, roll=q[:, 2])
print("1. Kinematics over", n, "random poses of the Table 1 workspace")
print(f"  max |inverse(forward(q)) - q| = {np.abs(q_back - q).max():.2e} rad")
h = 1e-6
Jp_fd = np.stack([(dev.tip_position(q + h * e) - dev.tip_position(q - h * e)) / (2 * h) for e in np.eye(4)], axis=-1)
print(f"  max |Jp - central differences| = {np.abs(dev.position_jacobian(q) - Jp_fd).max():.2e} m/rad")

# ----------------------------------------------------------------------------- 2. isotropy
print("\n2. Condition number of the rotational Jacobian (3x3 block), 1 deg grid, roll 0")
for half_deg in (45.0, 60.0):
    ws = DesiredWorkspace(pitch_range_deg=2 * half_deg, yaw_range_deg=2 * half_deg)
    cmap = condition_number_map(ws, step_deg=1.0)
    q1_deg, q2_deg = cmap.argmax_deg
    J3 = dev.jacobian(np.radians([q1_deg, q2_deg, 0.0, 20.0]))[:3, :3]
    closed = (1 + abs(np.sin(np.radians(q2_deg)))) / np.cos(np.radians(q2_deg))
    corner = dev.condition_number(np.radians([half_deg, half_deg, 0.0, 20.0]))
    print(f"  square +-{half_deg:.0f} deg: max kappa {cmap.max_kappa:.3f} at (q1, q2) = ({q1_deg:+.0f}, {q2_deg:+.0f}) deg; "
          f"SVD there {np.linalg.cond(J3):.3f}, closed form {closed:.3f}; corner {corner:.3f}")
print("  (paper, text on Fig. 7, q3 = 0: 'about 2, occurring at the boundaries of q1 and q2')")

# ----------------------------------------------------------------------------- 3. torques by J^T
MASS_KG, G = 1.0, 9.81  # the paper's 1 kg hanging weight (tracking tests, Sec. 3); standard gravity
Q1, Q2 = TABLE1_WORKSPACE.grid(1.0)
qg = np.column_stack([Q1.ravel(), Q2.ravel(), np.zeros(Q1.size), np.full(Q1.size, hi / dev.transmission_ratio)])
F_hold = np.tile([0.0, 0.0, -MASS_KG * G], (len(qg), 1))  # the device pushes up against gravity (+z)
tau = joint_torques_from_wrench(dev, qg, F_hold)  # tau = Jp^T F
dV = np.stack([(dev.tip_position(qg + h * e)[:, 2] - dev.tip_position(qg - h * e)[:, 2]) / (2 * h) for e in np.eye(4)], axis=-1)
print(f"\n3. Holding a {MASS_KG:g} kg payload at l = {hi * 1e3:.0f} mm over the Table 1 square (gravity along base +z)")
print(f"  max |tau| pitch {np.abs(tau[:, 0]).max():.3f} N m, yaw {np.abs(tau[:, 1]).max():.3f} N m, "
      f"insertion {np.abs(tau[:, 3]).max():.4f} N m (axial {np.abs(tau[:, 3]).max() / dev.transmission_ratio:.2f} N)")
print(f"  J^T F vs -m g dz_tip/dq by central differences: max diff {np.abs(tau + MASS_KG * G * dV).max():.2e} N m")
req = required_torques()
paper = {"pitch": 8.4, "yaw": 8.2, "roll": 1.05, "insertion": 0.21, "grasp": 0.06}  # Sec. 2.3, for comparison only
print("  Table 1 handle loads + 5 % (worst case over signs, roll -90..90 deg in 45 deg steps):")
for joint, need in req.items():
    print(f"    {joint:9s} ours {need:.3f} N m   (paper {paper[joint]} N m)")
print(f"  The {MASS_KG:g} kg is the test's external payload, inside Table 1's 5 N m moments ({np.abs(tau[:, 0]).max() / req['pitch']:.0%} "
      "of the pitch sizing), not the robot's weight that the 5 % (0.25 N m) covers; docs/haptic.md, 'The 1 kg load case'")

# ----------------------------------------------------------------------------- 4. the tracking bench as a diagram
from trocar.sim.haptic.tracking import (
    TrackingConfig,
    build_tracking_diagram,
    make_tracking_bench,
)
from trocar.system import SimulatedClock

cfg = TrackingConfig(n_laps=1, period_s=4.0)  # one 4 s lap of the 40 mm offset circle (assumed geometry, docs/haptic.md)
bench = make_tracking_bench(cfg, np.random.default_rng(1), dev)  # homing offsets, registration; tracker noise as it runs
diagram = build_tracking_diagram(bench)  # reference, tracker, tracker_log, controller, log, plant
rates = {n: diagram.rate_hz(n) for n in diagram.names}
print("\n4. Tracking test as a diagram:", ", ".join(f"{n} ({r:g} Hz)" if r else f"{n} (on each sample)" for n, r in rates.items()))
SimulatedClock(diagram, cfg.control_rate_hz).run(cfg.duration_s + 1.0 / cfg.control_rate_hz)
trk = diagram.system("tracker_log").arrays()
after = trk["t_sample_s"] >= cfg.ramp_s
p_des = bench.prep["p_des"][np.round(trk["t_sample_s"] * cfg.control_rate_hz).astype(int)]
p_meas = np.stack(trk["p_tip_tracker"])
d_mm = np.linalg.norm(p_meas - p_des, axis=1)[after] * 1e3
print(f"  {len(p_meas)} tracker samples; tracker tip vs desired after the ramp: rms {np.sqrt(np.mean(d_mm ** 2)):.2f} mm, max {d_mm.max():.2f} mm")
