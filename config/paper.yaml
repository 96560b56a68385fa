# The paper's Section 4.2 study (Huang & Wang 2023) as ROS 2 parameters; values as in
# ../shared/docs/MODEL.md.  Read by every node (ros2 run ... --ros-args --params-file) and by
# `uw-manipulator simulate/run --params`.  Sections are keyed `/**/<node>` (the node of that name
# in any namespace), so the file also serves a graph pushed into a namespace (`-r __ns:=/arm1`).
/**:
  ros__parameters:
    use_sim_time: true
    dt: 0.001              # control period T_s and plant step, s

/**/plant:
  ros__parameters:
    duration: 10.0         # s
    substeps: 0            # 0: fewest RK4 substeps with substep <= 0.25 ms (4 at 1 ms)
    mode: lockstep
    initial_position: [0.0, 0.0]
    initial_velocity: [0.0, 0.0]
    m1: 1.5
    m2: 1.5
    l1: 0.4
    l2: 0.4
    diameter1: 0.05
    diameter2: 0.05
    area1: 0.001964        # 19.64 cm², Table 2
    area2: 0.001964
    rho: 1000.0
    cd: 1.0
    cm: 1.0
    g: 9.81
    drag: true
    added_mass: true
    buoyancy: true
    gravity: true

/**/trajectory:
  ros__parameters:
    preset: section42      # theta_d1 = theta_d2 = 3 cos t + 2 sin 2t

/**/smc_controller:
  ros__parameters:
    kp: [50.0, 50.0]
    ki: [20.0, 20.0]
    kd: [5.0, 5.0]
    epsilon: [3500.0, 2500.0]
    use_nominal_model: true    # full nominal model (equal to the plant)

/**/fsmc_controller:
  ros__parameters:
    kp: [50.0, 50.0]
    ki: [20.0, 20.0]
    kd: [5.0, 5.0]
    epsilon: [1000.0, 750.0]
    s_scale: [30.0, 30.0]      # S_s
    sdot_scale: [100000.0, 100000.0]   # S_sdot
    use_nominal_model: true

/**/bsmc_controller:
  ros__parameters:
    kp: [50.0, 50.0]
    ki: [20.0, 20.0]
    kd: [5.0, 5.0]
    epsilon: [3500.0, 2500.0]
    boundary_layer: [200.0, 200.0]

/**/ctpd_controller:
  ros__parameters:
    kp: [100.0, 100.0]
    kv: [20.0, 20.0]
