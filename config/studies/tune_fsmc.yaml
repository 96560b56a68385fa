# Robust tuning of FSMC (issue 10): fuzzy output gains eps_f, the normalisations S_s and
# S_sdot, and the surface's kp, each trial scored on the same 8 draws of the mismatch of
# robustness.yaml (masses ±20 %, Cd and Cm ±50 %, rho ±3 %, disturbance, current).
#   uw-manipulator tune tune_fsmc.yaml --out tune         (README, Studies)
base: [paper.yaml]
controller: fsmc
duration: 10.0
seed: 1
vary:
  plant.m1: {relative: 0.2}
  plant.m2: {relative: 0.2}
  plant.cd: {relative: 0.5}
  plant.cm: {relative: 0.5}
  plant.rho: {relative: 0.03}
  plant.disturbance: {uniform: [[1, 0.0, 0.5, 0.0, 2, 0.0, 0.5, 0.0],
                                [1, 50.0, 10.0, 6.283185307179586, 2, 50.0, 10.0,
                                 6.283185307179586]]}
  plant.current: {uniform: [[-0.3, -0.3], [0.3, 0.3]]}
search:
  fsmc_controller.epsilon: {log_uniform: [[100.0, 100.0], [10000.0, 10000.0]]}     # N·m
  fsmc_controller.s_scale: {log_uniform: [[3.0, 3.0], [300.0, 300.0]]}
  fsmc_controller.sdot_scale: {log_uniform: [[1000.0, 1000.0], [10000000.0, 10000000.0]]}   # 1/s
  fsmc_controller.kp: {log_uniform: [[10.0, 10.0], [300.0, 300.0]]}               # 1/s
# Settled tracking error plus a price on chattering (torque above 20 Hz), summed over joints.
objective: {rms_error_settled: 1.0, chatter_rms: 0.001}
robust_over: {samples: 8}          # mean cost over these draws of vary
trials: 60
