# Overlay: control period T_s = 0.1 ms (Section 4.2's second case).  Use after paper.yaml.
/**:
  ros__parameters:
    dt: 0.0001
