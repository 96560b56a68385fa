# Robustness study (issue 10): how FSMC, SMC, BSMC and CT-PD track the Section 4.2 trajectory
# at T_s = 1 ms when the real arm differs from the controllers' nominal model (which stays the
# base file's), under a random sinusoidal disturbance torque and a random current.
#   uw-manipulator sweep robustness.yaml --out rob        (README, Studies)
base: [paper.yaml]
controllers: [fsmc, smc, bsmc, ctpd]
duration: 10.0             # s
samples: 200               # every controller runs every sample (paired)
seed: 1
tolerance: 0.05            # rad: the report's "within tolerance" on the settled RMS error
vary:
  plant.m1: {relative: 0.2}        # point masses ±20 %
  plant.m2: {relative: 0.2}
  plant.cd: {relative: 0.5}        # Morison drag and added-mass coefficients ±50 %
  plant.cm: {relative: 0.5}
  plant.rho: {relative: 0.03}      # water density ±3 %
  # One sinusoid per joint, (joint, amplitude N·m, omega rad/s, phase rad): 0-50 N·m,
  # 0.5-10 rad/s, any phase.
  plant.disturbance: {uniform: [[1, 0.0, 0.5, 0.0, 2, 0.0, 0.5, 0.0],
                                [1, 50.0, 10.0, 6.283185307179586, 2, 50.0, 10.0,
                                 6.283185307179586]]}
  plant.current: {uniform: [[-0.3, -0.3], [0.3, 0.3]]}   # m/s, uniform water velocity
