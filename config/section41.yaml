# Overlay for Section 4.1 (effect of each hydrodynamic term).  Use after paper.yaml, with one of
# the plant_*.yaml overlays.  A computed-torque PD designed on the rigid arm in air tracks
# theta_d1 = 2 sin 3t + 3 cos t, theta_d2 = -sin 2t - 2 cos t.
/**/trajectory:
  ros__parameters:
    preset: section41

/**/ctpd_controller:
  ros__parameters:
    kp: [100.0, 100.0]
    kv: [20.0, 20.0]
    nominal:                 # the controller's model knows no water
      drag: false
      added_mass: false
      buoyancy: false
